//! [`Generator`]: the low-level batched stepper in model space (SPEC 3-4 and 9.5), shared by
//! [`Crowd`](crate::Crowd) and [`Animator`](crate::Animator) and used directly by the parity tests.
//!
//! Rows `2i` and `2i+1` are partners. Each row holds its current token `X_t = [S_t, V_t]` (`2D` floats,
//! `D` the model's state width, SPEC 9.1) and the landmark frame it stands for.
//! [`Generator::step`] runs the network on every row's current token (head output `g`, `D` floats) and
//! replaces it by the next one.
//!
//! Landmark state (`D = 136`, `S` is the frame itself, SPEC 4):
//! - velocity head: `V_{t+1} = g`, `S_{t+1} = S_t + V_{t+1}`;
//! - delta head: `S_{t+1} = S_ref + g` (`S_ref` = the row's frame 0), `V_{t+1} = S_{t+1} - S_t`.
//!
//! Semantic state (`D = 4 + K`, SPEC 9.5, see [`state`](crate::state)): each row keeps the pose `P_r` of
//! its reference face, its identity `I` (from its own frame 0) and `S_ref = S_0`;
//! - velocity head: `S_{t+1} = C + bound(S_t + g - C)`; delta head: `S_{t+1} = C + bound(S_ref + g - C)`,
//!   `C = [S_0[0..4], 0, .., 0]` the row's frame-0 pose offset (zero for a reference row, the
//!   augmentation offset for a partner), so pose knees bound the change from the row's start;
//! - `V_{t+1} = S_{t+1} - S_t`; the frame is `decode(S_{t+1}; P_r, I)`;
//! - every step on which the bound engaged is counted per row ([`Generator::bound_engaged`]).
//!
//! Latent models (SPEC 9.7, [`latent`](crate::latent)) append `L` latent channels to every step token:
//! each row has a key (default [`latent_key`]`(0, row)`, set with [`Generator::set_latent`]) and an
//! amplitude; the step at frame `t` reads the eased knots of `t`.
//!
//! Slow layer (SPEC 9.8, [`slow`](crate::slow)): a model with one adds each row's slow offset `o_{t+1}`
//! (amplitude `a` per pair, [`Generator::set_slow`]; keys from the row's latent key) to the pre-bound
//! state `R` above and shows `T = C + bound(R + o_{t+1} - C)`: the frame is `decode(T)`, the bound and
//! its count act on `T`, while the token keeps `S_{t+1} = T - o_{t+1}` and `V_{t+1} = S_{t+1} - S_t`.
//! [`Generator::state`] is the shown state `T`, [`Generator::token_state`] the token's `S`. With `a = 0`
//! or no layer, every frame is bit-identical to the plain step.
//!
//! Activity envelope (SPEC 9.9, [`activity`](crate::activity)): a model with one multiplies each row's
//! head output `g` of the step producing frame `t + 1` by the row's gain `e_{t+1}` (amplitude `a` per
//! pair, [`Generator::set_activity`]; keys from the row's latent key) before the update above, so
//! `S_{t+1} = C + bound(S_t + e_{t+1} g - C)` (with the leak, slow layer and origin as they are). With
//! `a = 0` or no envelope, every frame is bit-identical to the plain step.
//!
//! Mode origin (SPEC 9.5, optional; [`Generator::set_mode_origin`], `m` in `[0, 1]`, default the
//! model's own, [`ModelInfo::mode_origin`](crate::weights::ModelInfo::mode_origin), 0 for a file
//! without the config key): a semantic row's origin is `O = [0, 0, 0, 0, m a_0]` (`a_0 = S_0[4..]`, its own start coefficients). The
//! tokens are measured from it: the start token is `[S_0 - O, V_0]`, `S_ref = S_0 - O`, a step shows
//! `T = C + bound(R + o_{t+1} + O - C)` and keeps the token `S_{t+1} = T - o_{t+1} - O`; teacher forcing
//! sets `S = s(x; P_r) - o_{t+1} - O`. With `m = 0` every frame is bit-identical to the rules above.
//!
//! Observed frames are teacher-forced with [`Generator::teacher_force`] after a step: the prediction is
//! replaced by the real frame's state `S` (the frame itself, or `s(x; P_r)`, minus the slow offset
//! `o_{t+1}` of a slow model), with `V = S - S_prev` (`S_prev` the state the step consumed). Nothing allocates after [`Generator::new`] (taps aside).

use std::sync::Arc;

use crate::activity::ActivityState;
use crate::alloc::try_zeroed;
use crate::config::OutputHead;
use crate::error::Error;
use crate::landmarks::{template_face, FRAME};
use crate::latent::{ease, latent_key, latent_normals};
use crate::model::{Model, Net};
use crate::rnn::RnnState;
use crate::slow::SlowState;
use crate::state::{FaceModel, Pose};
use crate::transformer::TransformerState;

// One per generator, matched once per step: boxing the larger variant would only add an indirection.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
enum NetState {
    Rnn(RnnState),
    Transformer(TransformerState),
}

pub use crate::layers::Tap;

/// Batched model-space stepper for `2 * pairs` rows.
#[derive(Clone, Debug)]
pub struct Generator {
    model: Arc<Model>,
    rows: usize,
    /// State width `D`.
    d: usize,
    net: NetState,
    /// Current tokens `(rows, 2D)`: `[S_t, V_t]`.
    x: Vec<f32>,
    /// State of each row's frame 0 `(rows, D)` (delta head).
    s_ref: Vec<f32>,
    /// States the last step consumed `(rows, D)`.
    s_prev: Vec<f32>,
    /// Head output of the last step `(rows, D)`; also tap scratch.
    out: Vec<f32>,
    /// Current landmark frame of each row `(rows, 136)` (the decoded state for semantic models).
    pos: Vec<f32>,
    /// Frame index of each row's current token.
    frame: Vec<u64>,
    /// Semantic: the pose of each row's reference face `P_r`.
    ref_pose: Vec<Pose>,
    /// Semantic: each row's frame-0 pose offset `C = S_0[0..4]`, the centre of its pose bounds.
    start_pose: Vec<[f32; 4]>,
    /// Semantic: each row's identity `I` `(rows, 136)`.
    identity: Vec<f32>,
    /// Semantic: steps on which the bound engaged, per row, since the row's start.
    engaged: Vec<u64>,
    /// Semantic: whether the bound engaged on the last step, per row.
    engaged_last: Vec<bool>,
    /// Latent channels `L` and frames per knot (SPEC 9.7; `L = 0`: none).
    lat: usize,
    hold: u64,
    /// Latent: step tokens `(rows, 2D + L)` `[S, V, z]` (empty without a latent).
    tok: Vec<f32>,
    /// Latent: each row's key, amplitude, current knot index and knots `k_j`, `k_{j+1}` `(rows, L)`.
    lat_key: Vec<u64>,
    lat_scale: Vec<f32>,
    lat_j: Vec<u64>,
    lat_k0: Vec<f32>,
    lat_k1: Vec<f32>,
    /// Slow layer (SPEC 9.8; `None` without one): every row's process, its amplitude `a`, the offset
    /// `o` of its current frame `(rows, D)` (0 beyond `S`) and its shown state `T` `(rows, D)`.
    slow: Option<SlowState>,
    slow_scale: Vec<f32>,
    slow_off: Vec<f32>,
    shown: Vec<f32>,
    /// Mode origin (SPEC 9.5): each row's `m` (initially the model's own, applied at its next start) and, for semantic
    /// models, its origin `O` `(rows, D)` (pose zeros) and whether it is on (`m != 0` at the start).
    mode_origin: Vec<f32>,
    origin: Vec<f32>,
    origin_on: Vec<bool>,
    /// Activity envelope (SPEC 9.9; `None` without one): every row's process, its amplitude `a` and the
    /// gain `e` of its last step (1 after a start).
    activity: Option<ActivityState>,
    act_scale: Vec<f32>,
    act_gain: Vec<f32>,
}

fn frame_ref(v: &[f32]) -> &[f32; FRAME] {
    v.first_chunk::<FRAME>().expect("a 136-float frame")
}

impl Generator {
    /// State for `pairs` pairs (`2 * pairs` rows). Every row starts at a zero frame with zero velocity
    /// (landmark models) or at the [`template_face`] with zero velocity (semantic models, whose encoder
    /// needs a real face); call [`Generator::start_pair`] to start real streams.
    ///
    /// `model` is a [`Model`] or an `Arc<Model>`. Errors: [`Error::BadArgument`] for zero pairs,
    /// [`Error::OutOfMemory`] when the state does not fit.
    pub fn new(model: impl Into<Arc<Model>>, pairs: usize) -> Result<Generator, Error> {
        let model: Arc<Model> = model.into();
        if pairs == 0 || pairs > (1 << 24) {
            return Err(Error::BadArgument(format!(
                "a generator needs 1..=16777216 pairs, got {pairs}"
            )));
        }
        let rows = 2 * pairs;
        let d = model.config().width();
        let net = match &model.net {
            Net::Rnn(w) => NetState::Rnn(RnnState::with_block(w, rows, model.block_rows())?),
            Net::Transformer(w) => NetState::Transformer(TransformerState::with_options(
                w,
                rows,
                model.kv_storage(),
                model.block_rows(),
            )?),
        };
        let semantic = model.face_model().is_some();
        let latent = model.config().latent();
        let lat = latent.channels;
        let slow = match model.slow_layer() {
            Some(w) => Some(SlowState::new(w, model.info().slow.hold, rows)?),
            None => None,
        };
        let slow_rows = if slow.is_some() { rows * d } else { 0 };
        let act = model.info().activity;
        let activity = act.is_on().then(|| ActivityState::new(act, rows));
        // the shown state `T`: with a slow layer or a mode origin it differs from the token's `S`
        let shown_rows = if semantic { rows * d } else { 0 };
        let mut g = Generator {
            rows,
            d,
            net,
            x: try_zeroed(rows * 2 * d)?,
            s_ref: try_zeroed(rows * d)?,
            s_prev: try_zeroed(rows * d)?,
            out: try_zeroed(rows * d.max(4))?,
            pos: try_zeroed(rows * FRAME)?,
            frame: vec![0; rows],
            ref_pose: vec![Pose::from_array([0.0; 4]); if semantic { rows } else { 0 }],
            start_pose: vec![[0.0; 4]; if semantic { rows } else { 0 }],
            identity: try_zeroed(if semantic { rows * FRAME } else { 0 })?,
            engaged: vec![0; rows],
            engaged_last: vec![false; rows],
            lat,
            hold: latent.hold.max(1) as u64,
            tok: try_zeroed(if lat > 0 { rows * (2 * d + lat) } else { 0 })?,
            lat_key: (0..rows as u64).map(|r| latent_key(0, r)).collect(),
            lat_scale: vec![1.0; rows],
            lat_j: vec![0; rows],
            lat_k0: try_zeroed(rows * lat)?,
            lat_k1: try_zeroed(rows * lat)?,
            slow,
            slow_scale: vec![1.0; rows],
            slow_off: try_zeroed(slow_rows)?,
            shown: try_zeroed(shown_rows)?,
            mode_origin: vec![model.info().mode_origin; rows],
            origin: try_zeroed(shown_rows)?,
            origin_on: vec![false; rows],
            activity,
            act_scale: vec![1.0; rows],
            act_gain: vec![1.0; rows],
            model,
        };
        let start: [f32; FRAME] = if semantic {
            std::array::from_fn(|r| template_face()[r / 2][r % 2])
        } else {
            [0.0; FRAME]
        };
        for p in 0..pairs {
            g.start_pair(
                p,
                [&start, &start],
                [&[0.0; FRAME]; 2],
                [&start, &start],
                None,
            );
        }
        Ok(g)
    }

    /// Number of rows (`2 * pairs`).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The state width `D` (136 landmark coordinates, or `4 + K`).
    pub fn width(&self) -> usize {
        self.d
    }

    /// The model.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// The face model of a semantic model (`None` for landmarks).
    pub fn face_model(&self) -> Option<&FaceModel> {
        self.model.face_model()
    }

    /// Sets the latent keys of pair `pair`'s rows and the amplitude of their latent (`scale`, clamped
    /// to `[0, 4]`, NaN = 1). Latent models (SPEC 9.7) restart their latent at the pair's current
    /// frame. The keys also key a slow layer (SPEC 9.8) and an activity envelope (SPEC 9.9): at frame 0
    /// (right after [`Generator::start_pair`]) they restart from the new keys, as if started with them;
    /// later their processes continue and only the draws not made yet use them. [`Generator::start_pair`]
    /// keeps the keys and amplitude a pair has (initially `latent_key(0, row)` and 1). Panics if
    /// `pair >= rows / 2`.
    pub fn set_latent(&mut self, pair: usize, keys: [u64; 2], scale: f32) {
        let scale = sanitize_scale(scale);
        for (k, key) in keys.into_iter().enumerate() {
            let r = 2 * pair + k;
            self.lat_key[r] = key;
            self.lat_scale[r] = scale;
            self.load_knots(r, self.frame[r] / self.hold);
            if let (Some(st), Some(w)) = (self.slow.as_mut(), self.model.slow_layer()) {
                if self.frame[r] == 0 {
                    st.start(w, r, key);
                } else {
                    st.rekey(r, key);
                }
            }
            if let Some(st) = self.activity.as_mut() {
                if self.frame[r] == 0 {
                    st.start(r, key);
                } else {
                    st.rekey(r, key);
                }
            }
        }
    }

    /// Sets the amplitude `a` of pair `pair`'s activity envelope (SPEC 9.9; `scale` clamped to `[0, 4]`,
    /// NaN = 1; 0 = off, 1 = as trained). It takes effect at once: the next step's gain uses it (the
    /// rows' level and AR(1) do not depend on `a`, so the gains from then on are those of a stream
    /// started with it). [`Generator::start_pair`] keeps it (initially 1). No effect without an
    /// envelope. Panics if `pair >= rows / 2`.
    pub fn set_activity(&mut self, pair: usize, scale: f32) {
        let scale = sanitize_scale(scale);
        self.act_scale[2 * pair] = scale;
        self.act_scale[2 * pair + 1] = scale;
    }

    /// The activity amplitude `a` of row `r` ([`Generator::set_activity`]).
    pub fn activity_scale(&self, r: usize) -> f32 {
        self.act_scale[r]
    }

    /// Whether the model has an activity envelope (SPEC 9.9).
    pub fn has_activity(&self) -> bool {
        self.activity.is_some()
    }

    /// The activity gain `e` row `r`'s last step multiplied its head output by (1 after a start and for
    /// `a = 0`); `None` without an envelope.
    pub fn activity_gain(&self, r: usize) -> Option<f32> {
        self.activity.as_ref()?;
        Some(self.act_gain[r])
    }

    /// The activity envelope's per-row process (SPEC 9.9; `None` without one).
    pub fn activity_state(&self) -> Option<&ActivityState> {
        self.activity.as_ref()
    }

    /// Sets the amplitude `a` of pair `pair`'s slow layer (SPEC 9.8; `scale` clamped to `[0, 4]`, NaN =
    /// 1; 0 = off, 1 = as trained), used from the next step on. [`Generator::start_pair`] keeps it
    /// (initially 1). No effect without a slow layer. Panics if `pair >= rows / 2`.
    pub fn set_slow(&mut self, pair: usize, scale: f32) {
        let scale = sanitize_scale(scale);
        self.slow_scale[2 * pair] = scale;
        self.slow_scale[2 * pair + 1] = scale;
    }

    /// Sets the mode origin `m` of pair `pair` (SPEC 9.5; clamped to `[0, 1]`, NaN = the model's own;
    /// 0 = the modes measured from the mean face, 1 = from the row's own start). The origin depends on
    /// the start, so the setting takes effect at the pair's next [`Generator::start_pair`] (which keeps
    /// it; initially the model's own, [`ModelInfo::mode_origin`](crate::weights::ModelInfo::mode_origin)):
    /// changing it mid-stream changes nothing until then. Landmark models ignore it. Panics if
    /// `pair >= rows / 2`.
    pub fn set_mode_origin(&mut self, pair: usize, m: f32) {
        let m = if m.is_nan() {
            self.model.info().mode_origin
        } else {
            m.clamp(0.0, 1.0)
        };
        self.mode_origin[2 * pair] = m;
        self.mode_origin[2 * pair + 1] = m;
    }

    /// The mode origin setting `m` of row `r` ([`Generator::set_mode_origin`]).
    pub fn mode_origin(&self, r: usize) -> f32 {
        self.mode_origin[r]
    }

    /// The slow amplitude `a` of row `r` ([`Generator::set_slow`]).
    pub fn slow_scale(&self, r: usize) -> f32 {
        self.slow_scale[r]
    }

    /// Whether the model has a slow layer (SPEC 9.8).
    pub fn has_slow(&self) -> bool {
        self.slow.is_some()
    }

    /// Row `r`'s knots `j` and `j + 1`.
    fn load_knots(&mut self, r: usize, j: u64) {
        let l = self.lat;
        if l == 0 {
            return;
        }
        self.lat_j[r] = j;
        latent_normals(self.lat_key[r], j, &mut self.lat_k0[r * l..(r + 1) * l]);
        latent_normals(self.lat_key[r], j + 1, &mut self.lat_k1[r * l..(r + 1) * l]);
    }

    /// Writes the step tokens `[S, V, z_t]` of every row (latent models).
    fn fill_tokens(&mut self) {
        let (d, l) = (self.d, self.lat);
        let w = 2 * d + l;
        for r in 0..self.rows {
            let t = self.frame[r];
            let j = t / self.hold;
            if j != self.lat_j[r] {
                if j == self.lat_j[r] + 1 {
                    // the usual case: shift the knots and draw one
                    self.lat_k0[r * l..(r + 1) * l]
                        .copy_from_slice(&self.lat_k1[r * l..(r + 1) * l]);
                    self.lat_j[r] = j;
                    latent_normals(self.lat_key[r], j + 1, &mut self.lat_k1[r * l..(r + 1) * l]);
                } else {
                    self.load_knots(r, j);
                }
            }
            let e = ease(t, self.hold);
            let sc = self.lat_scale[r];
            let dst = &mut self.tok[r * w..(r + 1) * w];
            dst[..2 * d].copy_from_slice(&self.x[r * 2 * d..(r + 1) * 2 * d]);
            let (k0, k1) = (
                &self.lat_k0[r * l..(r + 1) * l],
                &self.lat_k1[r * l..(r + 1) * l],
            );
            for c in 0..l {
                dst[2 * d + c] = sc * (k0[c] + e * (k1[c] - k0[c]));
            }
        }
    }

    /// Starts pair `pair` anew: rows `2 pair` and `2 pair + 1` get frame 0 `frames[k]`, initial landmark
    /// velocity `vel0[k]` and reference face `refs[k]` (normalised, 136 floats each); the recurrent
    /// state / KV cache and the bound counters of the pair are reset.
    ///
    /// Landmark models ignore `refs`: `S_0 = frames[k]`, `V_0 = vel0[k]`. Semantic models (SPEC 9.5):
    /// `P_r = P(refs[k])`, `S_0 = s(x_0; P_r)`, `V_0 = S_0 - s(x_0 - v_0; P_r)`, `I = y(x_0) - B a(x_0)`,
    /// `S_ref = S_0`. At inference the partner row's reference is the character's reference face.
    ///
    /// A slow layer and an activity envelope restart from the rows' current latent keys (the slow offset
    /// of frame 0 is 0). With a mode
    /// origin `m` ([`Generator::set_mode_origin`]) a semantic row's token is `[S_0 - O, V_0]` and
    /// `S_ref = S_0 - O`, `O = [0, 0, 0, 0, m S_0[4..]]`; `encode.state0` taps `S_0` itself.
    ///
    /// Taps (semantic): `encode.ref_pose (2, 4)`, `encode.state0 (2, D)`, `encode.vel0 (2, D)`,
    /// `encode.identity (2, 136)`; then the RNN's `h0`, `c0`, `pool0`.
    ///
    /// Panics if `pair >= rows / 2` (callers check their indices).
    pub fn start_pair(
        &mut self,
        pair: usize,
        frames: [&[f32; FRAME]; 2],
        vel0: [&[f32; FRAME]; 2],
        refs: [&[f32; FRAME]; 2],
        mut tap: Tap<'_>,
    ) {
        let _ftz = crate::kernels::fpenv::FlushDenormals::new();
        let (r0, d) = (2 * pair, self.d);
        let fm = self.model.face_model();
        for k in 0..2 {
            let r = r0 + k;
            let x = &mut self.x[r * 2 * d..(r + 1) * 2 * d];
            let (s, v) = x.split_at_mut(d);
            match fm {
                None => {
                    s.copy_from_slice(frames[k]);
                    v.copy_from_slice(vel0[k]);
                }
                Some(fm) => {
                    let pr = fm.pose(refs[k]);
                    fm.encode(frames[k], &pr, s);
                    let before: [f32; FRAME] = std::array::from_fn(|i| frames[k][i] - vel0[k][i]);
                    fm.encode(&before, &pr, v);
                    for (vi, si) in v.iter_mut().zip(s.iter()) {
                        *vi = si - *vi;
                    }
                    let id: &mut [f32; FRAME] = (&mut self.identity[r * FRAME..(r + 1) * FRAME])
                        .try_into()
                        .expect("a 136-float frame");
                    fm.identity(frames[k], id);
                    self.ref_pose[r] = pr;
                    self.start_pose[r] = [s[0], s[1], s[2], s[3]];
                    self.shown[r * d..(r + 1) * d].copy_from_slice(s);
                    let m = self.mode_origin[r];
                    let og = &mut self.origin[r * d..(r + 1) * d];
                    og.fill(0.0);
                    self.origin_on[r] = m != 0.0;
                    if m != 0.0 {
                        for i in 4..d {
                            og[i] = m * s[i];
                            s[i] -= og[i];
                        }
                    }
                }
            }
            self.s_ref[r * d..(r + 1) * d].copy_from_slice(&x[..d]);
            self.s_prev[r * d..(r + 1) * d].copy_from_slice(&x[..d]);
            self.pos[r * FRAME..(r + 1) * FRAME].copy_from_slice(frames[k]);
            self.frame[r] = 0;
            self.engaged[r] = 0;
            self.engaged_last[r] = false;
            if let (Some(st), Some(w)) = (self.slow.as_mut(), self.model.slow_layer()) {
                st.start(w, r, self.lat_key[r]);
                self.slow_off[r * d..(r + 1) * d].fill(0.0);
            }
            if let Some(st) = self.activity.as_mut() {
                st.start(r, self.lat_key[r]);
                self.act_gain[r] = 1.0;
            }
        }
        if let (Some(t), Some(_)) = (tap.as_mut(), fm) {
            let rows = |f: &dyn Fn(usize) -> Vec<f32>| [f(r0), f(r0 + 1)].concat();
            t(
                "encode.ref_pose",
                &rows(&|r| self.ref_pose[r].to_array().to_vec()),
            );
            t(
                "encode.state0",
                &rows(&|r| self.shown[r * d..(r + 1) * d].to_vec()),
            );
            t(
                "encode.vel0",
                &rows(&|r| self.x[r * 2 * d + d..(r + 1) * 2 * d].to_vec()),
            );
            t(
                "encode.identity",
                &self.identity[r0 * FRAME..(r0 + 2) * FRAME],
            );
        }
        match (&mut self.net, &self.model.net) {
            (NetState::Rnn(s), Net::Rnn(w)) => {
                s.init(w, &self.x[r0 * 2 * d..(r0 + 2) * 2 * d], r0, 2, &mut tap)
            }
            (NetState::Transformer(s), _) => s.reset(r0, 2),
            _ => unreachable!("state built from this model"),
        }
        self.load_knots(r0, 0);
        self.load_knots(r0 + 1, 0);
    }

    /// One frame for every row (free-running on the current tokens).
    pub fn step(&mut self) {
        self.step_tapped(None);
    }

    /// [`Generator::step`] reporting labelled intermediate activations to `tap`: `x` (the tokens), the
    /// network's stages, `head`, then `state (rows, D)` and `state_vel (rows, D)` (the token's), the head
    /// output under `velocity`, for a slow model `slow (rows, D)` (the offset `o_{t+1}`) and `shown
    /// (rows, D)` (`T`), `pos (rows, 136)` (the landmark frames) and, for semantic models, `engaged
    /// (rows)` (1 or 0). A model with an activity envelope taps, right after the network's `head`, `head`
    /// again with the gain applied (`e g`, what Python traces as `head`) and `activity (rows)` (`e_{t+1}`).
    pub fn step_tapped(&mut self, mut tap: Tap<'_>) {
        let _ftz = crate::kernels::fpenv::FlushDenormals::new(); // subnormals are slow; restored on return
        if let Some(t) = tap.as_mut() {
            t("x", &self.x);
        }
        let tokens: &[f32] = if self.lat > 0 {
            self.fill_tokens();
            if let Some(t) = tap.as_mut() {
                let (w, l) = (2 * self.d + self.lat, self.lat);
                let z: Vec<f32> = (0..self.rows)
                    .flat_map(|r| self.tok[r * w + w - l..(r + 1) * w].iter().copied())
                    .collect();
                t("latent", &z);
            }
            &self.tok
        } else {
            &self.x
        };
        match (&mut self.net, &self.model.net) {
            (NetState::Rnn(s), Net::Rnn(w)) => s.step(w, tokens, &mut self.out, &mut tap),
            (NetState::Transformer(s), Net::Transformer(w)) => {
                s.step(w, tokens, &mut self.out, &mut tap)
            }
            _ => unreachable!("state built from this model"),
        }
        if self.activity.is_some() {
            self.apply_activity(&mut tap);
        }
        let head = self.model.info().config.output();
        let d = self.d;
        let path = self.model.kernel_path();
        let fm = self.model.face_model();
        let semantic = fm.is_some();
        let leak = self.model.info().leak;
        // the log-scale coordinate's own mean reversion (SPEC 9.5; absent = `leak`)
        let leak_scale = self.model.info().leak_scale.unwrap_or(leak);
        let slow_w = self.model.slow_layer();
        let slow_gain = self.model.info().slow.gain;
        for r in 0..self.rows {
            let x = &mut self.x[r * 2 * d..(r + 1) * 2 * d];
            let o = &self.out[r * d..(r + 1) * d];
            let prev = &mut self.s_prev[r * d..(r + 1) * d];
            prev.copy_from_slice(&x[..d]);
            let (s, vel) = x.split_at_mut(d);
            match (head, fm) {
                (OutputHead::Velocity, None) => {
                    vel.copy_from_slice(o);
                    for (p, v) in s.iter_mut().zip(o) {
                        *p += v;
                    }
                }
                (OutputHead::Delta, None) => {
                    let sr = &self.s_ref[r * d..(r + 1) * d];
                    for i in 0..d {
                        let p = sr[i] + o[i];
                        vel[i] = p - s[i];
                        s[i] = p;
                    }
                }
                (head, Some(fm)) => {
                    let sr = &self.s_ref[r * d..(r + 1) * d];
                    match head {
                        OutputHead::Velocity if leak != 1.0 || leak_scale != 1.0 => {
                            // mean reversion towards the row's start (SPEC 9.5); coordinate 2 is the
                            // log-scale, with its own factor
                            for i in 0..d {
                                let r = if i == 2 { leak_scale } else { leak };
                                s[i] = sr[i] + r * (prev[i] - sr[i]) + o[i];
                            }
                        }
                        OutputHead::Velocity => {
                            for i in 0..d {
                                s[i] = prev[i] + o[i];
                            }
                        }
                        OutputHead::Delta => {
                            for i in 0..d {
                                s[i] = sr[i] + o[i];
                            }
                        }
                    }
                    // slow layer (SPEC 9.8): T = C + bound(R + o - C), the token keeps T - o
                    let mut on = false;
                    if let (Some(st), Some(w)) = (self.slow.as_mut(), slow_w) {
                        let scale = (self.slow_scale[r] as f64 * slow_gain as f64) as f32;
                        let off = &mut self.slow_off[r * d..(r + 1) * d];
                        st.offset(w, r, self.frame[r] + 1, scale, off);
                        on = scale != 0.0;
                        if on {
                            for i in 0..w.width() {
                                s[i] += off[i];
                            }
                        } else {
                            off.fill(0.0); // so teacher forcing subtracts an exact +0
                        }
                    }
                    // mode origin (SPEC 9.5): T = C + bound(R + o + O - C), the token keeps T - o - O
                    let og = &self.origin[r * d..(r + 1) * d];
                    let origin_on = self.origin_on[r];
                    if origin_on {
                        for i in 4..d {
                            s[i] += og[i];
                        }
                    }
                    let engaged = fm.bound_about(s, &self.start_pose[r]);
                    self.engaged_last[r] = engaged;
                    self.engaged[r] += engaged as u64;
                    self.shown[r * d..(r + 1) * d].copy_from_slice(s);
                    if let Some(w) = slow_w {
                        if on {
                            let off = &self.slow_off[r * d..(r + 1) * d];
                            for i in 0..w.width() {
                                s[i] -= off[i];
                            }
                        }
                    }
                    if origin_on {
                        for i in 4..d {
                            s[i] -= og[i];
                        }
                    }
                    for i in 0..d {
                        vel[i] = s[i] - prev[i];
                    }
                }
            }
            let p = &mut self.pos[r * FRAME..(r + 1) * FRAME];
            match fm {
                None => p.copy_from_slice(s),
                Some(fm) => {
                    let id = frame_ref(&self.identity[r * FRAME..(r + 1) * FRAME]);
                    let p: &mut [f32; FRAME] = p.try_into().expect("a 136-float frame");
                    let shown = &self.shown[r * d..(r + 1) * d];
                    fm.decode_on(shown, &self.ref_pose[r], id, p, path);
                }
            }
            self.frame[r] += 1;
        }
        if let Some(t) = tap.as_mut() {
            self.tap_token_half(0, "state", t);
            self.tap_token_half(d, "state_vel", t);
            t("velocity", &self.out[..self.rows * d]);
            if self.slow.is_some() {
                t("slow", &self.slow_off);
            }
            if self.slow.is_some() || self.origin_on.iter().any(|&o| o) {
                t("shown", &self.shown);
            }
            if semantic {
                for r in 0..self.rows {
                    self.out[r] = if self.engaged_last[r] { 1.0 } else { 0.0 };
                }
                t("engaged", &self.out[..self.rows]);
            }
            t("pos", &self.pos);
        }
    }

    /// The activity envelope (SPEC 9.9): multiplies every row's head output `g` by its gain `e_{t+1}`
    /// (rows with `a = 0` keep `g` as it is; their process still moves on), then taps `head` and
    /// `activity`.
    fn apply_activity(&mut self, tap: &mut Tap<'_>) {
        let Some(st) = self.activity.as_mut() else {
            return;
        };
        let d = self.d;
        for r in 0..self.rows {
            let a = self.act_scale[r];
            let e = st.gain(r, self.frame[r] + 1, a);
            self.act_gain[r] = e;
            if a != 0.0 {
                for g in &mut self.out[r * d..(r + 1) * d] {
                    *g *= e;
                }
            }
        }
        if let Some(t) = tap.as_mut() {
            t("head", &self.out[..self.rows * d]);
            t("activity", &self.act_gain);
        }
    }

    /// Copies `x[.., off..off + D]` of every row into the scratch `out` and taps it as `stage`.
    fn tap_token_half(&mut self, off: usize, stage: &str, t: &mut &mut dyn FnMut(&str, &[f32])) {
        let d = self.d;
        for r in 0..self.rows {
            let src = &self.x[r * 2 * d + off..r * 2 * d + off + d];
            self.out[r * d..(r + 1) * d].copy_from_slice(src);
        }
        t(stage, &self.out[..self.rows * d]);
    }

    /// Replaces the prediction of the last step by real frames `frames (rows, 136)` (teacher forcing):
    /// `S = frames` (landmarks) or `S = s(x; P_r)` (semantic; minus the slow offset `o_{t+1}` of the
    /// current frame for a slow model and the mode origin `O`; the shown state becomes `s(x; P_r)`), `V = S - S_prev` with
    /// `S_prev` the state the last step consumed; the row's landmark frame becomes the real one.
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
        let d = self.d;
        let fm = self.model.face_model();
        for r in 0..self.rows {
            let x = &mut self.x[r * 2 * d..(r + 1) * 2 * d];
            let f = frame_ref(&frames[r * FRAME..(r + 1) * FRAME]);
            let prev = &self.s_prev[r * d..(r + 1) * d];
            let (s, v) = x.split_at_mut(d);
            match fm {
                None => {
                    for i in 0..FRAME {
                        v[i] = f[i] - prev[i];
                        s[i] = f[i];
                    }
                }
                Some(fm) => {
                    fm.encode(f, &self.ref_pose[r], s);
                    self.shown[r * d..(r + 1) * d].copy_from_slice(s);
                    if self.slow.is_some() {
                        // an exact +0 beyond S and while the layer is off
                        for (si, o) in s.iter_mut().zip(&self.slow_off[r * d..(r + 1) * d]) {
                            *si -= o;
                        }
                    }
                    if self.origin_on[r] {
                        let og = &self.origin[r * d..(r + 1) * d];
                        for i in 4..d {
                            s[i] -= og[i];
                        }
                    }
                    for i in 0..d {
                        v[i] = s[i] - prev[i];
                    }
                }
            }
            self.pos[r * FRAME..(r + 1) * FRAME].copy_from_slice(f);
        }
        Ok(())
    }

    /// Current landmark frame of row `r` (136 floats: the last generated frame, decoded for semantic
    /// models, or frame 0 after a start).
    pub fn position(&self, r: usize) -> &[f32] {
        &self.pos[r * FRAME..(r + 1) * FRAME]
    }

    /// Current state of row `r` as shown (`D` floats; the landmark frame itself for landmark models):
    /// for semantic models the shown state `T` the frame decodes: the token's `S`, or `T = S + o + O`
    /// with a slow layer (SPEC 9.8) or a mode origin (SPEC 9.5).
    pub fn state(&self, r: usize) -> &[f32] {
        if !self.shown.is_empty() {
            &self.shown[r * self.d..(r + 1) * self.d]
        } else {
            self.token_state(r)
        }
    }

    /// The state `S` of row `r`'s current token (`D` floats): [`Generator::state`] without the slow
    /// offset and the mode origin (the same without either).
    pub fn token_state(&self, r: usize) -> &[f32] {
        &self.x[r * 2 * self.d..r * 2 * self.d + self.d]
    }

    /// The slow offset `o` of row `r`'s current frame (`D` floats, 0 beyond `S`); `None` without a slow
    /// layer.
    pub fn slow_offset(&self, r: usize) -> Option<&[f32]> {
        self.slow.as_ref()?;
        Some(&self.slow_off[r * self.d..(r + 1) * self.d])
    }

    /// Current velocity `V` of row `r` in state coordinates (`D` floats; landmark velocities for
    /// landmark models).
    pub fn velocity(&self, r: usize) -> &[f32] {
        &self.x[r * 2 * self.d + self.d..(r + 1) * 2 * self.d]
    }

    /// The pose `P_r` of row `r`'s reference face (`None` for landmark models).
    pub fn reference_pose(&self, r: usize) -> Option<Pose> {
        self.ref_pose.get(r).copied()
    }

    /// Row `r`'s identity `I` (136 floats, aligned shape space; `None` for landmark models).
    pub fn identity(&self, r: usize) -> Option<&[f32]> {
        self.identity.get(r * FRAME..(r + 1) * FRAME)
    }

    /// How many steps of row `r` engaged the bound since its start (always 0 for landmark models).
    pub fn bound_engaged(&self, r: usize) -> u64 {
        self.engaged[r]
    }

    /// Whether the bound engaged on row `r`'s last step.
    pub fn bound_engaged_last_step(&self, r: usize) -> bool {
        self.engaged_last[r]
    }

    /// Whether row `r`'s state, velocity and landmark frame are all finite. Nothing in a generator
    /// checks it by itself: a [`Crowd`](crate::Crowd) restarts a character whose row is not finite.
    pub fn row_is_finite(&self, r: usize) -> bool {
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        finite(&self.x[r * 2 * self.d..(r + 1) * 2 * self.d])
            && finite(self.position(r))
            && finite(self.shown.get(r * self.d..(r + 1) * self.d).unwrap_or(&[]))
    }

    /// Frame index of row `r`'s current positions (0 after a start).
    pub fn frame_index(&self, r: usize) -> u64 {
        self.frame[r]
    }
}

/// `scale` clamped to `[0, 4]`, NaN = 1 (the latent, slow and activity amplitudes).
fn sanitize_scale(scale: f32) -> f32 {
    if scale.is_nan() {
        1.0
    } else {
        scale.clamp(0.0, 4.0)
    }
}
