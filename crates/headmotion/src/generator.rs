//! [`Generator`]: the low-level batched stepper in model space (SPEC 3-4), shared by [`Crowd`](crate::Crowd)
//! and [`Animator`](crate::Animator) and used directly by the parity tests.
//!
//! Rows `2i` and `2i+1` are partners. Each row holds its current token `X_t = [P_t, V_t]` (272 floats).
//! [`Generator::step`] runs the network on every row's current token and replaces it by the next one:
//! - velocity head: `V_{t+1} = G(.)`, `P_{t+1} = P_t + V_{t+1}`;
//! - delta head: `P_{t+1} = P_ref + G(.)` (`P_ref` = the row's frame 0), `V_{t+1} = P_{t+1} - P_t`.
//!
//! Observed frames are teacher-forced with [`Generator::teacher_force`] after a step: the prediction is
//! replaced by the real frame `P`, with `V = P - P_t` (SPEC 3). Nothing allocates after [`Generator::new`].

use std::sync::Arc;

use crate::error::{try_zeroed, Error};
use crate::landmarks::{FRAME, TOKEN};
use crate::model::{Model, Net};
use crate::rnn::RnnState;
use crate::transformer::TransformerState;
use crate::weights::OutputHead;

#[derive(Clone, Debug)]
enum State {
    Rnn(RnnState),
    Transformer(TransformerState),
}

/// A tap receives `(stage, values (rows, n))` after each labelled stage of a step.
pub type Tap<'a> = Option<&'a mut dyn FnMut(&str, &[f32])>;

/// Batched model-space stepper for `2 * pairs` rows.
#[derive(Clone, Debug)]
pub struct Generator {
    model: Arc<Model>,
    rows: usize,
    state: State,
    /// Current tokens `(rows, 272)`.
    x: Vec<f32>,
    /// Frame 0 of each row `(rows, 136)` (delta head).
    p_ref: Vec<f32>,
    /// Positions the last step consumed `(rows, 136)`.
    p_prev: Vec<f32>,
    /// Head output of the last step `(rows, 136)`.
    out: Vec<f32>,
    /// Frame index of each row's current token.
    frame: Vec<u64>,
}

impl Generator {
    /// State for `pairs` pairs (`2 * pairs` rows), every row started at a zero frame with zero velocity.
    ///
    /// Errors: [`Error::BadArgument`] for zero pairs, [`Error::OutOfMemory`] when the state does not fit.
    pub fn new(model: Arc<Model>, pairs: usize) -> Result<Generator, Error> {
        if pairs == 0 || pairs > (1 << 24) {
            return Err(Error::BadArgument(format!(
                "a generator needs 1..=16777216 pairs, got {pairs}"
            )));
        }
        let rows = 2 * pairs;
        let state = match &model.net {
            Net::Rnn(w) => State::Rnn(RnnState::new(w, rows)?),
            Net::Transformer(w) => State::Transformer(TransformerState::new(w, rows)?),
        };
        let mut g = Generator {
            model,
            rows,
            state,
            x: try_zeroed(rows * TOKEN)?,
            p_ref: try_zeroed(rows * FRAME)?,
            p_prev: try_zeroed(rows * FRAME)?,
            out: try_zeroed(rows * FRAME)?,
            frame: vec![0; rows],
        };
        for p in 0..pairs {
            g.start_pair(
                p,
                [&[0.0; FRAME], &[0.0; FRAME]],
                [&[0.0; FRAME], &[0.0; FRAME]],
                None,
            );
        }
        Ok(g)
    }

    /// Number of rows (`2 * pairs`).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The model.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// Starts pair `pair` anew: rows `2 pair` and `2 pair + 1` get frame 0 `frames[k]` and initial velocity
    /// `vel0[k]` (normalised, 136 floats each); the recurrent state / KV cache of the pair is reset.
    ///
    /// Panics if `pair >= rows / 2` (callers check their indices).
    pub fn start_pair(
        &mut self,
        pair: usize,
        frames: [&[f32; FRAME]; 2],
        vel0: [&[f32; FRAME]; 2],
        mut tap: Tap<'_>,
    ) {
        let _ftz = crate::kernels::fpenv::FlushDenormals::new();
        let r0 = 2 * pair;
        for k in 0..2 {
            let r = r0 + k;
            let x = &mut self.x[r * TOKEN..(r + 1) * TOKEN];
            x[..FRAME].copy_from_slice(frames[k]);
            x[FRAME..].copy_from_slice(vel0[k]);
            self.p_ref[r * FRAME..(r + 1) * FRAME].copy_from_slice(frames[k]);
            self.p_prev[r * FRAME..(r + 1) * FRAME].copy_from_slice(frames[k]);
            self.frame[r] = 0;
        }
        match (&mut self.state, &self.model.net) {
            (State::Rnn(s), Net::Rnn(w)) => {
                s.init(w, &self.x[r0 * TOKEN..(r0 + 2) * TOKEN], r0, 2, &mut tap)
            }
            (State::Transformer(s), _) => s.reset(r0, 2),
            _ => unreachable!("state built from this model"),
        }
    }

    /// One frame for every row (free-running on the current tokens).
    pub fn step(&mut self) {
        self.step_tapped(None);
    }

    /// [`Generator::step`] reporting labelled intermediate activations to `tap`.
    pub fn step_tapped(&mut self, mut tap: Tap<'_>) {
        let _ftz = crate::kernels::fpenv::FlushDenormals::new(); // subnormals are slow; restored on return
        if let Some(t) = tap.as_mut() {
            t("x", &self.x);
        }
        match (&mut self.state, &self.model.net) {
            (State::Rnn(s), Net::Rnn(w)) => s.step(w, &self.x, &mut self.out, &mut tap),
            (State::Transformer(s), Net::Transformer(w)) => {
                s.step(w, &self.x, &mut self.out, &mut tap)
            }
            _ => unreachable!("state built from this model"),
        }
        let head = self.model.info().config.output();
        for r in 0..self.rows {
            let x = &mut self.x[r * TOKEN..(r + 1) * TOKEN];
            let o = &self.out[r * FRAME..(r + 1) * FRAME];
            let prev = &mut self.p_prev[r * FRAME..(r + 1) * FRAME];
            prev.copy_from_slice(&x[..FRAME]);
            let (pos, vel) = x.split_at_mut(FRAME);
            match head {
                OutputHead::Velocity => {
                    vel.copy_from_slice(o);
                    for (p, v) in pos.iter_mut().zip(o) {
                        *p += v;
                    }
                }
                OutputHead::Delta => {
                    let pr = &self.p_ref[r * FRAME..(r + 1) * FRAME];
                    for i in 0..FRAME {
                        let p = pr[i] + o[i];
                        vel[i] = p - pos[i];
                        pos[i] = p;
                    }
                }
            }
            self.frame[r] += 1;
        }
        if let Some(t) = tap.as_mut() {
            for r in 0..self.rows {
                let x = &self.x[r * TOKEN..(r + 1) * TOKEN];
                self.out[r * FRAME..(r + 1) * FRAME].copy_from_slice(&x[FRAME..]);
            }
            t("velocity", &self.out);
            for r in 0..self.rows {
                let x = &self.x[r * TOKEN..(r + 1) * TOKEN];
                self.out[r * FRAME..(r + 1) * FRAME].copy_from_slice(&x[..FRAME]);
            }
            t("pos", &self.out);
        }
    }

    /// Replaces the prediction of the last step by real frames `frames (rows, 136)` (teacher forcing):
    /// `P = frames`, `V = P - P_prev` with `P_prev` the positions the last step consumed.
    ///
    /// Errors: [`Error::BadArgument`] if `frames` is not `rows * 136` long.
    pub fn teacher_force(&mut self, frames: &[f32]) -> Result<(), Error> {
        if frames.len() != self.rows * FRAME {
            return Err(Error::BadArgument(format!(
                "teacher_force needs {} floats, got {}",
                self.rows * FRAME,
                frames.len()
            )));
        }
        for r in 0..self.rows {
            let x = &mut self.x[r * TOKEN..(r + 1) * TOKEN];
            for i in 0..FRAME {
                let p = frames[r * FRAME + i];
                x[FRAME + i] = p - self.p_prev[r * FRAME + i];
                x[i] = p;
            }
        }
        Ok(())
    }

    /// Current positions of row `r` (the last generated frame, or frame 0 after a start).
    pub fn position(&self, r: usize) -> &[f32] {
        &self.x[r * TOKEN..r * TOKEN + FRAME]
    }

    /// Current velocities of row `r`.
    pub fn velocity(&self, r: usize) -> &[f32] {
        &self.x[r * TOKEN + FRAME..(r + 1) * TOKEN]
    }

    /// Frame index of row `r`'s current positions (0 after a start).
    pub fn frame_index(&self, r: usize) -> u64 {
        self.frame[r]
    }
}
