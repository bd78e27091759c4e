-- Tokens expire (when made with an expiry) and can be revoked; both are checked on every
-- request, and an open session of a revoked token is closed.
ALTER TABLE tokens ADD COLUMN expires_at BIGINT;
ALTER TABLE tokens ADD COLUMN revoked_at BIGINT;
