-- A history entry says what happened (claimed, released, a refinement requested or proposed, a
-- proposal accepted or rejected, …), not only the status the job is in after it. Entries
-- written before this column read their event from their status (and `released`).
ALTER TABLE job_events ADD COLUMN event TEXT;
