-- Every 256 edits the whole session model (undo history included) is stored beside the log, so
-- rebuilding a session reads it and the edits after it instead of the whole log.
ALTER TABLE sessions ADD COLUMN snapshot_seq BIGINT;
ALTER TABLE sessions ADD COLUMN snapshot_json TEXT;
