-- The session's state is rebuilt from its edit log; the snapshot beside it was written on every
-- edit and never read.
ALTER TABLE sessions DROP COLUMN snapshot_json;
