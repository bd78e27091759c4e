//! The client half of the edit stream (`docs/api.md`): numbers edits, coalesces pose edits, keeps
//! every edit until the server acknowledges it and resends what is unacknowledged after a
//! reconnect. Pure bookkeeping, no IO: the WebSocket code feeds it events and sends what
//! [`EditStream::frames_to_send`] returns, so the rules are tested natively.

use std::collections::VecDeque;

use xrcal_shared::protocol::{ClientFrame, Edit, SessionSnapshot};

/// At most this many pose edits per second reach the server (`docs/api.md`: ~30).
pub const MAX_POSE_EDITS_PER_SECOND: f64 = 30.0;

/// What the indicator shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamStatus {
    /// No connection (yet, or lost): edits are kept and sent after the reconnect.
    Offline,
    /// Connected, edits on the way or not yet durable.
    Saving,
    /// Connected, every edit is durable.
    Saved,
}

impl StreamStatus {
    /// The indicator's words.
    pub fn label(self) -> &'static str {
        match self {
            Self::Offline => "offline: edits kept, reconnecting",
            Self::Saving => "saving…",
            Self::Saved => "saved",
        }
    }
}

/// What makes two pending edits the same for coalescing: the pose, or one anchor's moves.
fn coalescing_key(edit: &Edit) -> Option<String> {
    match edit {
        Edit::SetPose { .. } => Some(String::new()),
        Edit::MoveAnchor(anchor) => Some(anchor.id.clone()),
        _ => None,
    }
}

/// The numbering, queue and resend state of one session's edits.
#[derive(Debug, Default)]
pub struct EditStream {
    /// Edits numbered but not acknowledged, in `seq` order.
    unacked: VecDeque<ClientFrame>,
    /// Edits not numbered yet that a newer one of the same kind replaces (coalescing): the
    /// pose, and moves of one anchor (by id), in the order they first came.
    pending: Vec<Edit>,
    /// The highest `seq` the server holds durably.
    acked: u64,
    /// The highest `seq` written on the current connection.
    sent_up_to: u64,
    /// When the last pose edit was numbered, milliseconds.
    last_pose_ms: Option<f64>,
    /// Whether a connection is open and its state received.
    connected: bool,
    /// Set by a `seq_conflict`: the next state renumbers (see [`Self::on_state`]).
    renumber_on_state: bool,
}

impl EditStream {
    /// An empty stream, offline.
    pub fn new() -> Self {
        Self::default()
    }

    /// Queues an edit. Pose edits, and moves of the same anchor, are coalesced: only the newest
    /// between two sends goes out. Any other edit first numbers what is pending, so the order is
    /// kept.
    pub fn push(&mut self, edit: Edit) {
        if let Some(key) = coalescing_key(&edit) {
            match self
                .pending
                .iter_mut()
                .find(|p| coalescing_key(p).as_ref() == Some(&key))
            {
                Some(slot) => *slot = edit,
                None => self.pending.push(edit),
            }
            return;
        }
        self.number_pending();
        self.number(edit);
    }

    fn number_pending(&mut self) {
        for edit in std::mem::take(&mut self.pending) {
            self.number(edit);
        }
    }

    fn next_seq(&self) -> u64 {
        self.unacked.back().map_or(self.acked, |frame| frame.seq) + 1
    }

    fn number(&mut self, edit: Edit) {
        let seq = self.next_seq();
        self.unacked.push_back(ClientFrame { seq, edit });
    }

    /// The frames to write now (JSON text): the pending pose if the rate allows, and every
    /// numbered edit not yet written on this connection. Nothing while offline.
    pub fn frames_to_send(&mut self, now_ms: f64) -> Vec<String> {
        let pose_interval_ms = 1000.0 / MAX_POSE_EDITS_PER_SECOND;
        let pose_is_due = self
            .last_pose_ms
            .is_none_or(|last| now_ms - last >= pose_interval_ms);
        if pose_is_due && self.connected && !self.pending.is_empty() {
            self.number_pending();
            self.last_pose_ms = Some(now_ms);
        }
        if !self.connected {
            return Vec::new();
        }
        let mut frames = Vec::new();
        for frame in &self.unacked {
            if frame.seq > self.sent_up_to {
                // Serialising our own protocol types cannot fail.
                if let Ok(text) = serde_json::to_string(frame) {
                    frames.push(text);
                }
                self.sent_up_to = frame.seq;
            }
        }
        frames
    }

    /// `{"ack": seq}`: everything up to `seq` is durable.
    pub fn on_ack(&mut self, seq: u64) {
        self.acked = self.acked.max(seq);
        while self.unacked.front().is_some_and(|f| f.seq <= seq) {
            self.unacked.pop_front();
        }
    }

    /// `{"state": …}` (on connect, after undo/redo, after a refusal): the server holds
    /// `last_seq`. Returns the edits the snapshot does not include yet, which the caller replays
    /// on it.
    ///
    /// Normally our unacknowledged edits keep their numbers: those up to `last_seq` are probably
    /// durable (their ack was lost with the connection) and are sent again, so that the server
    /// confirms each (an ack) or says another device wrote that seq (`seq_conflict`); assuming
    /// them durable from `last_seq` alone would lose them silently when a second device wrote.
    /// After a `seq_conflict` every unacknowledged edit is renumbered to follow `last_seq`.
    pub fn on_state(&mut self, snapshot: &SessionSnapshot) -> Vec<Edit> {
        self.connected = true;
        let last_seq = snapshot.last_seq;
        self.acked = last_seq;
        let mut later: Vec<Edit> = if std::mem::take(&mut self.renumber_on_state) {
            for (frame, seq) in self.unacked.iter_mut().zip(last_seq + 1..) {
                frame.seq = seq;
            }
            self.unacked.iter().map(|f| f.edit.clone()).collect()
        } else {
            self.unacked
                .iter()
                .filter(|f| f.seq > last_seq)
                .map(|f| f.edit.clone())
                .collect()
        };
        self.sent_up_to = self.unacked.front().map_or(last_seq, |f| f.seq - 1);
        later.extend(self.pending.iter().cloned());
        later
    }

    /// `{"error": {"code": "seq_conflict"}}`: another connection of this claim (a second
    /// device) wrote under one of our numbers; the server closes the connection. Also
    /// `seq_gap`: our numbers skip past the server's. Either way the next state renumbers every
    /// unacknowledged edit after the server's `last_seq`.
    pub fn on_conflict(&mut self) {
        self.renumber_on_state = true;
    }

    /// `{"error": {"code": "bad_edit"}}`: the first unacknowledged edit was refused (it used
    /// no seq); it is dropped. The state the server sends next renumbers the rest.
    pub fn on_refused(&mut self) {
        self.unacked.pop_front();
        self.renumber_on_state = true;
    }

    /// The connection closed: what was written but not acknowledged is written again after
    /// the reconnect.
    pub fn on_disconnected(&mut self) {
        self.connected = false;
        self.sent_up_to = self.acked;
    }

    /// For the indicator.
    pub fn status(&self) -> StreamStatus {
        if !self.connected {
            StreamStatus::Offline
        } else if self.unacked.is_empty() && self.pending.is_empty() {
            StreamStatus::Saved
        } else {
            StreamStatus::Saving
        }
    }

    /// Edits not durable yet (numbered or pending).
    pub fn unacknowledged(&self) -> usize {
        self.unacked.len() + self.pending.len()
    }

    /// The highest acknowledged `seq`.
    pub fn acked(&self) -> u64 {
        self.acked
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use xrcal_shared::pose::{PoseMatrix, RigidTransform};

    fn pose(x: f64) -> Edit {
        let transform =
            RigidTransform::from_rotation_vector(glam::DVec3::ZERO, glam::DVec3::new(x, 0.0, 0.0));
        Edit::SetPose {
            camera_from_lidar: PoseMatrix::from(transform),
        }
    }

    fn seqs(frames: &[String]) -> Vec<u64> {
        frames
            .iter()
            .map(|f| {
                serde_json::from_str::<ClientFrame>(f)
                    .map(|c| c.seq)
                    .unwrap_or(0)
            })
            .collect()
    }

    fn snapshot(last_seq: u64) -> SessionSnapshot {
        SessionSnapshot {
            last_seq,
            camera_from_lidar: PoseMatrix::from(RigidTransform::IDENTITY),
            anchors: Vec::new(),
            can_undo: false,
            can_redo: false,
        }
    }

    #[test]
    fn poses_are_coalesced_to_the_rate_limit() {
        let mut stream = EditStream::new();
        stream.on_state(&snapshot(0));
        let mut sent = Vec::new();
        // 300 pose edits over one second, one every 3.33 ms.
        for i in 0..300 {
            let now = f64::from(i) * 1000.0 / 300.0;
            stream.push(pose(f64::from(i)));
            sent.extend(stream.frames_to_send(now));
        }
        assert!(
            (29..=31).contains(&sent.len()),
            "{} pose frames in one second",
            sent.len()
        );
        assert_eq!(seqs(&sent), (1..=sent.len() as u64).collect::<Vec<_>>());
        // The newest pose goes out once the interval has passed.
        sent = stream.frames_to_send(2000.0);
        let last: ClientFrame = serde_json::from_str(&sent[0]).unwrap_or(ClientFrame {
            seq: 0,
            edit: Edit::Undo {},
        });
        assert_eq!(last.edit, pose(299.0));
    }

    #[test]
    fn other_edits_keep_their_order_after_a_pending_pose() {
        let mut stream = EditStream::new();
        stream.on_state(&snapshot(4));
        assert_eq!(seqs(&stream.frames_to_send(0.0)), Vec::<u64>::new());
        stream.push(pose(1.0));
        stream.frames_to_send(0.0);
        stream.push(pose(2.0));
        stream.push(Edit::Undo {});
        let frames = stream.frames_to_send(1.0);
        assert_eq!(
            seqs(&frames),
            [6, 7],
            "the pending pose goes before the undo"
        );
        assert!(frames[1].contains("undo"));
    }

    #[test]
    fn unacknowledged_edits_are_resent_after_a_reconnect_without_gaps() {
        let mut stream = EditStream::new();
        stream.on_state(&snapshot(0));
        for _ in 0..5 {
            stream.push(Edit::Redo {});
        }
        assert_eq!(seqs(&stream.frames_to_send(0.0)), [1, 2, 3, 4, 5]);
        stream.on_ack(2);
        assert_eq!(stream.status(), StreamStatus::Saving);
        stream.on_disconnected();
        // Edits made while offline are kept.
        stream.push(Edit::Undo {});
        assert!(stream.frames_to_send(10.0).is_empty());
        assert_eq!(stream.status(), StreamStatus::Offline);
        // The server got 3 before the cut (its ack was lost): 3 is taken to be in the snapshot
        // and sent again, for the server to confirm it.
        let replay = stream.on_state(&snapshot(3));
        assert_eq!(replay.len(), 3);
        assert_eq!(seqs(&stream.frames_to_send(20.0)), [3, 4, 5, 6]);
        stream.on_ack(6);
        assert_eq!(stream.status(), StreamStatus::Saved);
        assert_eq!(stream.acked(), 6);
    }

    #[test]
    fn a_refused_edit_is_dropped_and_the_rest_renumbered() {
        let mut stream = EditStream::new();
        stream.on_state(&snapshot(10));
        stream.push(Edit::Undo {});
        stream.push(Edit::Redo {});
        assert_eq!(seqs(&stream.frames_to_send(0.0)), [11, 12]);
        // 11 refused; the server then says it is at 10 and ignored 12 as a gap.
        stream.on_refused();
        let replay = stream.on_state(&snapshot(10));
        assert_eq!(replay, [Edit::Redo {}]);
        assert_eq!(seqs(&stream.frames_to_send(1.0)), [11]);
    }

    #[test]
    fn edits_that_a_second_device_took_the_numbers_of_are_renumbered_not_lost() {
        let mut stream = EditStream::new();
        stream.on_state(&snapshot(20));
        stream.push(Edit::Redo {});
        stream.push(Edit::Undo {});
        assert_eq!(seqs(&stream.frames_to_send(0.0)), [21, 22]);
        // Another device wrote 21 and 22 meanwhile: the server refuses our 21, sends its state
        // and closes.
        stream.on_conflict();
        let replay = stream.on_state(&snapshot(22));
        assert_eq!(
            replay,
            [Edit::Redo {}, Edit::Undo {}],
            "neither is in the snapshot"
        );
        assert_eq!(seqs(&stream.frames_to_send(1.0)), [23, 24]);
        stream.on_disconnected();
        // The reconnect's state: nothing new; both are sent again under their new numbers.
        let replay = stream.on_state(&snapshot(22));
        assert_eq!(replay.len(), 2);
        assert_eq!(seqs(&stream.frames_to_send(2.0)), [23, 24]);
        stream.on_ack(24);
        assert_eq!(stream.status(), StreamStatus::Saved);
        assert_eq!(stream.acked(), 24);
    }

    #[test]
    fn a_lost_ack_is_confirmed_by_the_server_not_assumed() {
        let mut stream = EditStream::new();
        stream.on_state(&snapshot(20));
        stream.push(Edit::Redo {});
        assert_eq!(seqs(&stream.frames_to_send(0.0)), [21]);
        stream.on_disconnected();
        // The server is at 22 after the cut: our 21, or another device's 21 and 22.
        assert!(stream.on_state(&snapshot(22)).is_empty());
        assert_eq!(
            seqs(&stream.frames_to_send(1.0)),
            [21],
            "sent again to be confirmed"
        );
        assert_eq!(stream.status(), StreamStatus::Saving);
        // It was another device's: renumbered after the server's state.
        stream.on_conflict();
        assert_eq!(stream.on_state(&snapshot(22)), [Edit::Redo {}]);
        assert_eq!(seqs(&stream.frames_to_send(2.0)), [23]);
    }

    #[test]
    fn a_gap_renumbers_after_the_servers_state() {
        let mut stream = EditStream::new();
        stream.on_state(&snapshot(10));
        stream.push(Edit::Redo {});
        assert_eq!(seqs(&stream.frames_to_send(0.0)), [11]);
        // The server is behind our numbering (say, restored from an older backup): seq_gap
        // with its state, and the edit goes again right after it, not forever as 11.
        stream.on_conflict();
        assert_eq!(stream.on_state(&snapshot(8)), [Edit::Redo {}]);
        assert_eq!(seqs(&stream.frames_to_send(1.0)), [9]);
        stream.on_ack(9);
        stream.push(Edit::Undo {});
        assert_eq!(seqs(&stream.frames_to_send(2.0)), [10]);
    }

    #[test]
    fn anchor_moves_coalesce_per_anchor_and_keep_their_order_with_the_pose() {
        let moved = |id: &str, x: f64| {
            Edit::MoveAnchor(xrcal_shared::protocol::Anchor {
                id: id.to_owned(),
                point_in_lidar: [x, 0.0, 0.0],
                pixel: [10.0, 20.0],
            })
        };
        let mut stream = EditStream::new();
        stream.on_state(&snapshot(0));
        stream.frames_to_send(0.0);
        for i in 0..10 {
            stream.push(moved("a", f64::from(i)));
            stream.push(pose(f64::from(i)));
            stream.push(moved("b", f64::from(i)));
        }
        assert_eq!(
            stream.unacknowledged(),
            3,
            "one move per anchor and one pose"
        );
        let frames: Vec<ClientFrame> = stream
            .frames_to_send(100.0)
            .iter()
            .filter_map(|f| serde_json::from_str(f).ok())
            .collect();
        assert_eq!(
            frames.iter().map(|f| f.edit.clone()).collect::<Vec<_>>(),
            [moved("a", 9.0), pose(9.0), moved("b", 9.0)]
        );
    }

    #[test]
    fn a_fresh_client_continues_the_servers_numbering() {
        let mut stream = EditStream::new();
        stream.push(pose(3.0));
        assert_eq!(stream.status(), StreamStatus::Offline);
        let replay = stream.on_state(&snapshot(41));
        assert_eq!(replay, [pose(3.0)], "the pending pose is replayed locally");
        assert_eq!(seqs(&stream.frames_to_send(0.0)), [42]);
    }
}
