//! A fixed-timestep clock: the animation advances in whole 1/25 s frames, independent of how
//! often the window repaints.
//!
//! Each repaint calls [`FixedStep::advance`] with the current time `now` (seconds). The elapsed
//! wall time times the playback speed goes into an accumulator; every whole frame period it
//! holds is one animation step:
//!
//! ```text
//! acc += (now - last) * speed;  steps = floor(acc / dt);  acc -= steps * dt
//! ```
//!
//! A long stall (a dragged window, a breakpoint) would otherwise be caught up all at once, so a
//! single repaint takes at most [`FixedStep::max_steps`] steps and drops the rest of the backlog.

/// Frames per second of every model ([`headmotion::landmarks::FPS`]), as the clock's `f64`.
pub const FPS: f64 = headmotion::landmarks::FPS as f64;

/// The fixed-step accumulator described in the module doc.
#[derive(Debug, Clone)]
pub struct FixedStep {
    /// Seconds per step (`1 / FPS`).
    pub dt: f64,
    /// Most steps taken in one [`FixedStep::advance`] call.
    pub max_steps: usize,
    acc: f64,
    last: Option<f64>,
}

impl Default for FixedStep {
    fn default() -> Self {
        FixedStep {
            dt: 1.0 / FPS,
            max_steps: 8,
            acc: 0.0,
            last: None,
        }
    }
}

impl FixedStep {
    /// How many steps to take at time `now` (seconds, any origin) with playback `speed`
    /// (1 = real time). The first call only starts the clock. Non-finite or backwards time and a
    /// non-positive or non-finite speed take no step.
    pub fn advance(&mut self, now: f64, speed: f64) -> usize {
        let Some(last) = self.last.replace(now) else {
            return 0;
        };
        let elapsed = now - last;
        if !elapsed.is_finite() || elapsed <= 0.0 || !speed.is_finite() || speed <= 0.0 {
            return 0;
        }
        self.acc += elapsed * speed;
        // the epsilon keeps exact multiples of dt (a 50 Hz display: 0.02 + 0.02) from rounding down
        let steps = (self.acc / self.dt + 1e-6).floor();
        let taken = steps.min(self.max_steps as f64);
        self.acc = if steps > taken {
            0.0
        } else {
            self.acc - taken * self.dt
        };
        taken as usize
    }

    /// Forget the accumulated time and the last timestamp (after a pause: resuming must not
    /// replay the paused interval).
    pub fn pause(&mut self) {
        self.acc = 0.0;
        self.last = None;
    }

    /// Drop the time accumulated so far but keep the clock running: used when the steps due
    /// could not all be computed within a frame's budget, so the animation slows down instead
    /// of piling up work.
    pub fn drop_backlog(&mut self) {
        self.acc = 0.0;
    }

    /// Where the current time lies between the last step and the next one due, in `[0, 1]`
    /// (`acc / dt`): the fraction a renderer interpolates by (`Crowd::frame_at`) to draw smooth
    /// motion on a display faster than 25 Hz.
    pub fn alpha(&self) -> f32 {
        let a = self.acc / self.dt;
        if a.is_finite() {
            a.clamp(0.0, 1.0) as f32
        } else {
            1.0
        }
    }

    /// Seconds until the next step is due at playback `speed` (for scheduling a repaint).
    pub fn until_next(&self, speed: f64) -> f64 {
        if !(speed.is_finite() && speed > 0.0) {
            return self.dt;
        }
        ((self.dt - self.acc) / speed).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alpha_is_the_fraction_of_the_frame_period_elapsed() {
        let mut c = FixedStep::default();
        assert_eq!(c.alpha(), 0.0);
        c.advance(0.0, 1.0);
        c.advance(0.01, 1.0); // a quarter of 40 ms
        assert!((c.alpha() - 0.25).abs() < 1e-4);
        assert_eq!(c.advance(0.05, 1.0), 1); // 50 ms: one step, 10 ms left
        assert!((c.alpha() - 0.25).abs() < 1e-4);
        c.pause();
        assert_eq!(c.alpha(), 0.0);
    }

    #[test]
    fn independent_of_repaint_rate() {
        for hz in [30.0, 60.0, 144.0, 240.0, 17.0] {
            let mut c = FixedStep::default();
            let mut steps = 0;
            let frames = (hz * 10.0) as usize;
            for i in 0..=frames {
                steps += c.advance(i as f64 / hz, 1.0);
            }
            // 10 s of wall time = 250 steps, up to one pending in the accumulator
            assert!((249..=250).contains(&steps), "{hz} Hz: {steps}");
        }
    }

    #[test]
    fn speed_scales_and_stalls_are_capped() {
        let mut c = FixedStep::default();
        c.advance(0.0, 2.0);
        let mut steps = 0;
        for i in 1..=100 {
            steps += c.advance(i as f64 / 100.0, 2.0);
        }
        assert!((49..=50).contains(&steps), "{steps}");
        assert_eq!(c.advance(100.0, 1.0), c.max_steps);
        assert_eq!(c.advance(100.0 + 0.5 / FPS, 1.0), 0, "backlog was dropped");
        assert_eq!(c.advance(f64::NAN, 1.0), 0);
        assert_eq!(c.advance(200.0, 0.0), 0);
        assert_eq!(
            c.advance(150.0, 1.0),
            0,
            "time going backwards takes no step"
        );
    }

    #[test]
    fn exact_periods_do_not_round_down() {
        let mut c = FixedStep::default();
        c.advance(0.0, 1.0);
        let mut t = 0.0;
        for i in 1..=1000 {
            t += 1.0 / FPS;
            assert_eq!(c.advance(t, 1.0), 1, "period {i}");
        }
    }

    #[test]
    fn dropped_backlog_is_not_replayed() {
        let mut c = FixedStep::default();
        c.advance(0.0, 1.0);
        assert_eq!(c.advance(0.5 / FPS, 1.0), 0);
        c.drop_backlog();
        assert_eq!(
            c.advance(1.2 / FPS, 1.0),
            0,
            "the half frame before the drop is gone"
        );
        assert_eq!(c.advance(1.7 / FPS, 1.0), 1);
    }

    #[test]
    fn pause_forgets_elapsed_time() {
        let mut c = FixedStep::default();
        c.advance(0.0, 1.0);
        c.pause();
        assert_eq!(c.advance(50.0, 1.0), 0);
        assert_eq!(c.advance(50.0 + 1.0 / FPS + 1e-9, 1.0), 1);
    }
}
