-- Automatic refinement requests of calibration sessions and their outcome. The proposal is
-- shown to the person, who accepts it (as a pose edit) or ignores it; it never changes the
-- session by itself.
CREATE TABLE refinements (
    refine_id     TEXT PRIMARY KEY,
    job_id        TEXT NOT NULL REFERENCES jobs (job_id),
    token_id      TEXT NOT NULL,
    state         TEXT NOT NULL CHECK (state IN ('queued', 'done', 'failed')),
    request_json  TEXT NOT NULL,
    proposal_json TEXT,
    error         TEXT,
    created_at    BIGINT NOT NULL,
    finished_at   BIGINT
);
CREATE INDEX refinements_by_job ON refinements (job_id, created_at);
