//! The CPU time of recent frames, for the in-browser benchmark: every frame, the frames that
//! changed the scene (what a drag costs), and each frame split into its phases so a slow frame
//! can be blamed on a part: reading the WebXR runtime, our input handling, the solver and scene
//! updates, or the draw calls. The wasm time of a frame is all of it but the runtime's part.

use std::collections::VecDeque;

use serde_json::{Value, json};

/// Frames kept per history.
pub const FRAME_HISTORY: usize = 600;

/// The parts of a frame, in the order a frame runs them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Reading the WebXR runtime: viewer, views, controller poses and buttons. That is the
    /// browser's code, not ours: JavaScript under IWER here, native in a headset's browser.
    Runtime,
    /// Applying the hands (grabs, sticks, buttons); empty on the desktop, whose input arrives as
    /// DOM events between frames.
    Input,
    /// The edit stream, the anchor solver, the depth map and overlays, the panel.
    Update,
    /// Clearing and the draw calls of every view.
    Draw,
}

impl Phase {
    const ALL: [Self; 4] = [Self::Runtime, Self::Input, Self::Update, Self::Draw];

    fn name(self) -> &'static str {
        match self {
            Self::Runtime => "runtime",
            Self::Input => "input",
            Self::Update => "update",
            Self::Draw => "draw",
        }
    }
}

/// One frame's times, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameSample {
    pub total_ms: f64,
    pub phase_ms: [f64; 4],
}

/// Times a frame from a clock (milliseconds): [`Self::end`] closes the phase that ran since the
/// last mark.
#[derive(Debug, Clone, Copy)]
pub struct FrameTimer {
    started_ms: f64,
    last_mark_ms: f64,
    sample: FrameSample,
}

impl FrameTimer {
    pub fn start(now_ms: f64) -> Self {
        Self {
            started_ms: now_ms,
            last_mark_ms: now_ms,
            sample: FrameSample::default(),
        }
    }

    /// Charges the time since the previous mark to `phase`.
    pub fn end(&mut self, phase: Phase, now_ms: f64) {
        let index = Phase::ALL.iter().position(|p| *p == phase).unwrap_or(0);
        self.sample.phase_ms[index] += now_ms - self.last_mark_ms;
        self.last_mark_ms = now_ms;
    }

    pub fn finish(mut self, now_ms: f64) -> FrameSample {
        self.sample.total_ms = now_ms - self.started_ms;
        self.sample
    }
}

/// Rolling histories of frame times.
#[derive(Debug, Default)]
pub struct FrameCost {
    all_ms: VecDeque<f64>,
    /// Each frame less its runtime phase: the time in our wasm.
    wasm_ms: VecDeque<f64>,
    changed_ms: VecDeque<f64>,
    changed_wasm_ms: VecDeque<f64>,
    phase_ms: [VecDeque<f64>; 4],
    /// Frames recorded so far.
    pub total: u64,
}

fn push(history: &mut VecDeque<f64>, value_ms: f64) {
    if history.len() == FRAME_HISTORY {
        history.pop_front();
    }
    history.push_back(value_ms);
}

/// Median and 95th percentile (nearest rank); `None` for no samples.
pub fn median_p95(values_ms: &VecDeque<f64>) -> (Option<f64>, Option<f64>) {
    let mut sorted: Vec<f64> = values_ms.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    let at = |q: f64| {
        (!sorted.is_empty()).then(|| sorted[((sorted.len() - 1) as f64 * q).round() as usize])
    };
    (at(0.5), at(0.95))
}

impl FrameCost {
    pub fn record(&mut self, sample: FrameSample, changed_scene: bool) {
        let wasm_ms = sample.total_ms - sample.phase_ms[0];
        push(&mut self.all_ms, sample.total_ms);
        push(&mut self.wasm_ms, wasm_ms);
        if changed_scene {
            push(&mut self.changed_ms, sample.total_ms);
            push(&mut self.changed_wasm_ms, wasm_ms);
        }
        for (history, value_ms) in self.phase_ms.iter_mut().zip(sample.phase_ms) {
            push(history, value_ms);
        }
        self.total += 1;
    }

    /// The statistics as the debug state reports them.
    pub fn summary(&self) -> Value {
        let (median, p95) = median_p95(&self.all_ms);
        let (changed_median, changed_p95) = median_p95(&self.changed_ms);
        let (wasm_median, wasm_p95) = median_p95(&self.wasm_ms);
        let (changed_wasm_median, changed_wasm_p95) = median_p95(&self.changed_wasm_ms);
        let phases: serde_json::Map<String, Value> = Phase::ALL
            .iter()
            .zip(&self.phase_ms)
            .map(|(phase, history)| {
                let (median, p95) = median_p95(history);
                (
                    phase.name().to_owned(),
                    json!({ "median_ms": median, "p95_ms": p95 }),
                )
            })
            .collect();
        json!({
            "count": self.all_ms.len(),
            "total": self.total,
            "cpu_ms_median": median,
            "cpu_ms_p95": p95,
            "changed_count": self.changed_ms.len(),
            "changed_cpu_ms_median": changed_median,
            "changed_cpu_ms_p95": changed_p95,
            "wasm_ms_median": wasm_median,
            "wasm_ms_p95": wasm_p95,
            "changed_wasm_ms_median": changed_wasm_median,
            "changed_wasm_ms_p95": changed_wasm_p95,
            "phases": phases,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_add_up_to_the_frame_and_histories_roll() {
        let mut timer = FrameTimer::start(10.0);
        timer.end(Phase::Runtime, 10.25);
        timer.end(Phase::Input, 10.5);
        timer.end(Phase::Update, 12.0);
        timer.end(Phase::Draw, 13.0);
        let sample = timer.finish(13.25);
        assert_eq!(sample.phase_ms, [0.25, 0.25, 1.5, 1.0]);
        assert_eq!(sample.total_ms, 3.25);

        let mut cost = FrameCost::default();
        for i in 0..(FRAME_HISTORY + 100) {
            let sample = FrameSample {
                total_ms: i as f64 + 1.0,
                phase_ms: [1.0, 0.0, i as f64, 0.0],
            };
            cost.record(sample, i % 2 == 0);
        }
        assert_eq!(cost.total, (FRAME_HISTORY + 100) as u64);
        let summary = cost.summary();
        assert_eq!(summary["count"], FRAME_HISTORY);
        // The oldest 100 frames rolled out: 100..=699 (+ 1 ms runtime), median at rank 300.
        assert_eq!(summary["cpu_ms_median"], 401.0);
        assert_eq!(summary["cpu_ms_p95"], 670.0);
        assert_eq!(summary["wasm_ms_median"], 400.0);
        assert_eq!(summary["phases"]["runtime"]["p95_ms"], 1.0);
        assert_eq!(summary["changed_count"], 350);
        assert_eq!(summary["phases"]["update"]["median_ms"], 400.0);
        assert_eq!(summary["phases"]["input"]["p95_ms"], 0.0);
    }
}
