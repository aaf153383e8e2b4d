"""The database schema as versioned migrations (docs/store.md, "Schema").

This is the contract between the daemon (the one writer) and the dashboard, ``status`` and ``export``
(readers). Times are UNIX seconds (float, UTC). Coordinates are in the site frame (metres, z up).
Matrices are JSON arrays (row-major 4x4 / 3x3). A cloud BLOB is ``N*3`` little-endian float32 xyz
followed by ``N*3`` uint8 rgb (see :mod:`edgeagent.store.blobs`).

Add a migration by appending to :data:`MIGRATIONS`; never edit one that has shipped.
"""

from __future__ import annotations

__all__ = ["MIGRATIONS", "SCHEMA_VERSION"]

MIGRATIONS: tuple[str, ...] = (
    # 1: initial schema
    """
    CREATE TABLE cameras (
        name TEXT PRIMARY KEY,
        url_masked TEXT NOT NULL,          -- password replaced by ***
        mount TEXT NOT NULL CHECK (mount IN ('fixed', 'ptz', 'crane')),
        enabled INTEGER NOT NULL DEFAULT 1
    );
    CREATE TABLE camera_state (
        camera TEXT PRIMARY KEY REFERENCES cameras(name),
        state TEXT NOT NULL CHECK (state IN ('live', 'reconnecting', 'down', 'disabled')),
        last_frame_time REAL,
        fps REAL,
        frames INTEGER NOT NULL DEFAULT 0,
        rejected_frames INTEGER NOT NULL DEFAULT 0,   -- black, frozen, undecodable
        reconnects INTEGER NOT NULL DEFAULT 0,        -- total since start
        reconnects_1h INTEGER NOT NULL DEFAULT 0,
        stalls_1h INTEGER NOT NULL DEFAULT 0,
        quality TEXT,                                 -- connection-quality label: good, fair, poor
        last_error TEXT,                              -- masked
        updated REAL NOT NULL
    );
    CREATE TABLE registrations (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        time REAL NOT NULL,
        camera TEXT NOT NULL REFERENCES cameras(name),
        survey_image TEXT,
        method TEXT NOT NULL,                         -- 2dfm-ransac | pnp
        simulated INTEGER NOT NULL DEFAULT 0,         -- 1 when made with the simulated pointmap model
        status TEXT NOT NULL CHECK (status IN ('ok', 'rejected', 'failed')),
        reason TEXT,
        n_matches INTEGER,
        n_pairs INTEGER,                              -- 3D-3D pairs (2dfm) or 2D-3D pairs (pnp)
        n_inliers INTEGER,
        inlier_ratio REAL,
        inlier_rmse_m REAL,
        scale REAL,
        scale_spread REAL,                            -- IQR / median of the pairwise ratios
        world_from_camera TEXT,                       -- JSON 4x4 (Sim3 or rigid), frame camera -> site
        centre_x REAL, centre_y REAL, centre_z REAL,  -- camera centre, site frame (m)
        yaw_deg REAL, pitch_deg REAL, roll_deg REAL,  -- camera orientation, site frame
        timings_ms TEXT,                              -- JSON {stage: ms}
        extras TEXT                                   -- JSON: focal_px, reproj_rmse_px, cross-check, ...
    );
    CREATE INDEX registrations_camera_time ON registrations(camera, time);
    CREATE TABLE clouds (
        registration_id INTEGER PRIMARY KEY REFERENCES registrations(id) ON DELETE CASCADE,
        camera TEXT NOT NULL,
        time REAL NOT NULL,
        point_count INTEGER NOT NULL,
        min_x REAL, min_y REAL, min_z REAL,
        max_x REAL, max_y REAL, max_z REAL,
        data BLOB NOT NULL
    );
    CREATE INDEX clouds_camera_time ON clouds(camera, time);
    CREATE TABLE alarms (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        camera TEXT,                                  -- NULL for agent-wide alarms (e.g. store_failing)
        kind TEXT NOT NULL,                           -- stream_down, stream_frozen, registration_failing,
                                                      -- quality_degraded, scale_unstable, pose_drift, store_failing
        severity TEXT NOT NULL CHECK (severity IN ('info', 'warning', 'critical')),
        raised REAL NOT NULL,
        cleared REAL,                                 -- NULL while active
        message TEXT NOT NULL,
        acknowledged REAL                             -- time acknowledged, NULL if not
    );
    CREATE INDEX alarms_active ON alarms(cleared, camera, kind);
    CREATE TABLE agent (
        id INTEGER PRIMARY KEY CHECK (id = 1),
        pid INTEGER NOT NULL,
        version TEXT NOT NULL,
        started REAL NOT NULL,
        last_beat REAL NOT NULL,
        config_hash TEXT,
        site_name TEXT,
        status TEXT                                   -- one-line summary (as sent to systemd STATUS=)
    );
    """,
    # 2: per-camera pose baseline for pose_drift; index for retention by age
    """
    CREATE TABLE baselines (
        camera TEXT PRIMARY KEY REFERENCES cameras(name) ON DELETE CASCADE,
        time REAL NOT NULL,                           -- when the baseline was set
        centre_x REAL NOT NULL, centre_y REAL NOT NULL, centre_z REAL NOT NULL,  -- site frame (m)
        camera_rotation TEXT NOT NULL,                -- JSON 3x3, camera -> site
        n_registrations INTEGER NOT NULL              -- ok registrations it was averaged from
    );
    CREATE INDEX registrations_time ON registrations(time);
    """,
    # 3: the notification outbox (edgeagent.notify): one row per alarm raise, clear and acknowledge,
    # written in the alarm's own transaction; one delivery cursor per configured sink
    """
    CREATE TABLE outbox (
        id INTEGER PRIMARY KEY AUTOINCREMENT,         -- delivery order
        event_id TEXT NOT NULL UNIQUE,                -- stable across redeliveries: receivers dedup by it
        time REAL NOT NULL,                           -- of the transition
        alarm_id INTEGER NOT NULL,                    -- alarms.id (the alarm row may be gone after retention)
        camera TEXT,                                  -- NULL for agent-wide alarms
        kind TEXT NOT NULL,
        state TEXT NOT NULL CHECK (state IN ('raised', 'cleared', 'acknowledged')),
        severity TEXT NOT NULL,
        message TEXT NOT NULL,                        -- masked
        metrics TEXT NOT NULL                         -- JSON: the camera's key figures at that moment
    );
    CREATE TABLE outbox_sinks (
        sink TEXT PRIMARY KEY,                        -- kind:masked URL (no secret)
        last_id INTEGER NOT NULL,                     -- newest outbox.id delivered (or skipped by min_severity)
        delivered INTEGER NOT NULL DEFAULT 0,
        dropped INTEGER NOT NULL DEFAULT 0,           -- events removed by the bound before this sink got them
        updated REAL NOT NULL
    );
    """,
    # 4: the scheduler's figures per camera, written by the agent's heartbeat: the configured and the
    # achieved tick interval (median seconds start to start), ticks run, ticks skipped and by reason
    """
    ALTER TABLE camera_state ADD COLUMN interval_s REAL;
    ALTER TABLE camera_state ADD COLUMN achieved_interval_s REAL;
    ALTER TABLE camera_state ADD COLUMN ticks INTEGER NOT NULL DEFAULT 0;
    ALTER TABLE camera_state ADD COLUMN ticks_skipped INTEGER NOT NULL DEFAULT 0;
    ALTER TABLE camera_state ADD COLUMN skip_reasons TEXT;              -- JSON {busy, stale, late: n}
    """,
    # 5: the dashboard's view of each camera: its last processed frame as one small JPEG, replaced each time
    # (one row per camera, so the table is bounded by the number of cameras)
    """
    CREATE TABLE thumbnails (
        camera TEXT PRIMARY KEY REFERENCES cameras(name) ON DELETE CASCADE,
        registration_id INTEGER,                      -- registrations.id (may be gone after retention)
        time REAL NOT NULL,                           -- of the frame
        status TEXT NOT NULL,                         -- of its registration: ok, rejected, failed
        width INTEGER NOT NULL, height INTEGER NOT NULL,  -- of the JPEG, pixels
        jpeg BLOB NOT NULL,
        points TEXT                                   -- JSON [[x, y], ...] thumbnail pixels, or NULL
    );
    """,
    # 6: the live site model (edgeagent.sitemodel): one row, its voxel rows as a compressed npz BLOB, replaced
    # whole at each save (edgeagent.store.sitemodel)
    """
    CREATE TABLE sitemodel (
        id INTEGER PRIMARY KEY CHECK (id = 1),
        updated REAL,                                 -- time of the newest cloud fused (NULL: none yet)
        saved REAL NOT NULL,                          -- when this row was written
        n_clouds INTEGER NOT NULL,                    -- clouds fused since the model was created
        meta TEXT NOT NULL,                           -- JSON: format, grid, params, cameras
        data BLOB NOT NULL                            -- npz of the voxel rows (edgeagent.sitemodel.model)
    );
    """,
    # 7: the site model's change regions as the daemon last found them (edgeagent.sitemodel.live), for the
    # dashboard's Changes pane and the site_changed event; a region keeps its row (and id) across refreshes
    # while it overlaps the one found before, so it is notified once
    """
    CREATE TABLE site_changes (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        kind TEXT NOT NULL CHECK (kind IN ('added', 'removed')),
        voxels INTEGER NOT NULL,
        volume_m3 REAL NOT NULL,
        min_x REAL NOT NULL, min_y REAL NOT NULL, min_z REAL NOT NULL,  -- bounding box, site frame (m)
        max_x REAL NOT NULL, max_y REAL NOT NULL, max_z REAL NOT NULL,
        cameras TEXT NOT NULL,                        -- JSON list of camera names
        first_seen REAL,                              -- of its voxels (UNIX s)
        last_seen REAL,
        detected REAL NOT NULL,                       -- when the daemon first found the region
        updated REAL NOT NULL,                        -- the last refresh that found it
        active INTEGER NOT NULL DEFAULT 1,            -- 0: the last refresh did not find it
        notified REAL                                 -- when its site_changed event was queued (NULL: none)
    );
    CREATE INDEX site_changes_active_detected ON site_changes(active, detected);
    """,
    # 8: site model rows that could not be read, set aside whole (edgeagent.store.sitemodel) so that the daemon
    # starts a fresh model instead of failing; kept for a look, never read back by the daemon
    """
    CREATE TABLE sitemodel_set_aside (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        set_aside REAL NOT NULL,                      -- when (UNIX s)
        reason TEXT NOT NULL,                         -- why it could not be read
        updated REAL, saved REAL, n_clouds INTEGER,   -- as the sitemodel row had them
        meta TEXT, data BLOB
    );
    """,
    # 9: each camera's self-calibration (edgeagent.registration.self_calibration): its state and, once
    # fitted, its intrinsics; one row per camera, replaced at each change, read back when the daemon starts
    """
    CREATE TABLE calibrations (
        camera TEXT PRIMARY KEY REFERENCES cameras(name) ON DELETE CASCADE,
        updated REAL NOT NULL,                        -- of the last change (fit made or refused, dropped)
        state TEXT NOT NULL CHECK (state IN ('collecting', 'calibrated', 'failed')),
        focal_px REAL, k1 REAL, k2 REAL,              -- NULL until fitted
        rmse_px REAL,                                 -- reprojection RMSE of the fit
        data TEXT NOT NULL                            -- JSON: the whole state (CameraCalibration.todict)
    );
    """,
    # 10: which acceptance decided a registration ('pnp' or 'sim3'; its status, reason and inlier_rmse_m are
    # that gate's) and the Sim3's own verdict beside it ('ok' or the reason it would reject; NULL when no
    # Sim3 was fitted), no longer only in extras
    """
    ALTER TABLE registrations ADD COLUMN gate TEXT;
    ALTER TABLE registrations ADD COLUMN sim3_verdict TEXT;
    """,
    # 11: the as-planned IFC's elements as the daemon last judged them against the site model (edgeagent.progress.live,
    # edgeagent.store.progress): one row per element of the plan, its confirmed status and the evidence of the
    # last judgement; a differing status replaces the stored one only after progress.confirm judgements in a row
    """
    CREATE TABLE progress_elements (
        global_id TEXT PRIMARY KEY,                   -- IfcRoot.GlobalId
        ifc_class TEXT NOT NULL,
        name TEXT NOT NULL,
        storey TEXT NOT NULL,                         -- the nearest IfcBuildingStorey's name ('' for none)
        status TEXT NOT NULL CHECK (status IN ('built', 'partly built', 'not built', 'unseen')),  -- confirmed
        observed_fraction REAL,                       -- of the last judgement (NULL: nothing seen)
        seen_fraction REAL NOT NULL,                  -- of the last judgement
        cameras TEXT NOT NULL,                        -- JSON list of camera names, of the last judgement
        first_seen REAL, last_seen REAL,              -- evidence of the last judgement (UNIX s)
        first_judged REAL NOT NULL,                   -- when the element was first judged
        judged_at REAL NOT NULL,                      -- the last judgement
        changed_at REAL,                              -- when the status last changed (NULL: as first judged)
        previous_status TEXT,                         -- the status before that change
        pending_status TEXT,                          -- a differing status judged in a row, not yet confirmed
        pending_count INTEGER NOT NULL DEFAULT 0      -- how many judgements in a row said pending_status
    );
    CREATE INDEX progress_elements_changed ON progress_elements(changed_at);
    """,
    # 12: why an element is judged not built though its surface is occupied (temporary work in its place:
    # 'hollow', 'enclosed', 'low top'; edgeagent.progress.status), of the last judgement; NULL for none
    """
    ALTER TABLE progress_elements ADD COLUMN reason TEXT;
    """,
    # 13: a cloud's sight points (edgeagent.cloudops.sight_points): the frame's points beyond site.aoi, depth for
    # the site model's free-space test only; M*3 float32 little-endian, NULL for none (older rows, or none kept)
    """
    ALTER TABLE clouds ADD COLUMN sight BLOB;
    """,
)

SCHEMA_VERSION = len(MIGRATIONS)
