-- xrcal schema, SQLite dialect. Keep in step with migrations/postgres/0001_init.sql: the same
-- tables, columns and indexes; only id generation differs. Integers and timestamps are BIGINT
-- (timestamps in milliseconds since the Unix epoch, UTC); JSON is TEXT; no booleans, so one set
-- of queries reads both backends.

-- Bearer tokens. Only a hash of the secret is stored.
CREATE TABLE tokens (
    token_id   TEXT PRIMARY KEY,
    token_hash TEXT NOT NULL UNIQUE,
    role       TEXT NOT NULL CHECK (role IN ('vehicle', 'staff', 'operator', 'admin')),
    vehicle_id TEXT,
    name       TEXT,
    created_at BIGINT NOT NULL
);

-- One uploaded MCAP file. `response_json` is the 201 body, replayed for a repeated
-- Idempotency-Key. NULL keys never collide (SQL treats NULLs as distinct).
CREATE TABLE scans (
    scan_id         TEXT PRIMARY KEY,
    vehicle_id      TEXT NOT NULL,
    idempotency_key TEXT,
    blob_key        TEXT NOT NULL,
    size_bytes      BIGINT NOT NULL,
    sha256_hex      TEXT NOT NULL,
    lidar_frame     TEXT NOT NULL,
    points          BIGINT NOT NULL,
    created_at      BIGINT NOT NULL,
    response_json   TEXT NOT NULL,
    UNIQUE (vehicle_id, idempotency_key)
);

-- One calibration job per camera of a scan.
CREATE TABLE jobs (
    job_id            TEXT PRIMARY KEY,
    scan_id           TEXT NOT NULL REFERENCES scans (scan_id),
    vehicle_id        TEXT NOT NULL,
    camera            TEXT NOT NULL,
    status            TEXT NOT NULL CHECK (status IN
        ('received', 'meshing', 'ready', 'claimed', 'submitted', 'delivered', 'failed')),
    error             TEXT,
    created_at        BIGINT NOT NULL,
    updated_at        BIGINT NOT NULL,
    camera_model_json TEXT NOT NULL,
    initial_pose_json TEXT NOT NULL,
    frames_json       TEXT NOT NULL,
    image_blob_key    TEXT,
    mesh_vertices     BIGINT,
    mesh_triangles    BIGINT,
    -- The claim (lease) of a staff member: their token id and display name.
    claimed_by        TEXT,
    claimed_by_name   TEXT,
    claim_expires_at  BIGINT,
    result_json       TEXT,
    delivered_at      BIGINT
);
CREATE INDEX jobs_by_created ON jobs (created_at DESC, job_id DESC);
CREATE INDEX jobs_by_status ON jobs (status, created_at DESC, job_id DESC);
CREATE INDEX jobs_by_vehicle ON jobs (vehicle_id, created_at DESC, job_id DESC);
CREATE INDEX jobs_by_scan ON jobs (scan_id);

-- Every status a job entered, in order (`id` orders events with the same `at`).
CREATE TABLE job_events (
    id     INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id TEXT NOT NULL REFERENCES jobs (job_id),
    status TEXT NOT NULL,
    at     BIGINT NOT NULL,
    detail TEXT
);
CREATE INDEX job_events_by_job ON job_events (job_id, id);

-- The background work queue. A `running` item whose lease expired belongs to a dead worker and
-- may be claimed again.
CREATE TABLE work (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    kind             TEXT NOT NULL,
    subject          TEXT NOT NULL,
    payload          TEXT NOT NULL,
    priority         BIGINT NOT NULL,
    state            TEXT NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed')),
    attempts         BIGINT NOT NULL,
    max_attempts     BIGINT NOT NULL,
    run_after        BIGINT NOT NULL,
    lease_owner      TEXT,
    lease_expires_at BIGINT,
    last_error       TEXT,
    created_at       BIGINT NOT NULL,
    updated_at       BIGINT NOT NULL
);
CREATE INDEX work_by_due ON work (state, run_after, priority);
CREATE INDEX work_by_lease ON work (state, lease_expires_at);

-- The durable edit log of a calibration session, and the state after its last edit.
CREATE TABLE session_edits (
    job_id    TEXT NOT NULL REFERENCES jobs (job_id),
    seq       BIGINT NOT NULL,
    edit_json TEXT NOT NULL,
    token_id  TEXT NOT NULL,
    at        BIGINT NOT NULL,
    PRIMARY KEY (job_id, seq)
);
CREATE TABLE sessions (
    job_id        TEXT PRIMARY KEY REFERENCES jobs (job_id),
    last_seq      BIGINT NOT NULL,
    snapshot_json TEXT NOT NULL,
    updated_at    BIGINT NOT NULL
);
