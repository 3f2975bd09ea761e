//! Networks with the LSTM-TD3 layout, their parameters, and the [`HistoryEncoder`] trait.
//!
//! Every parameter is a candle [`Var`] registered under a PyTorch-style name in a
//! [`VarMap`], initialised from the crate's seeded RNG with PyTorch's default
//! `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` (LSTM: `fan_in = hidden`).

use candle_core::{D, DType, Device, Tensor, Var};
use candle_nn::VarMap;
use rand_chacha::ChaCha8Rng;

use crate::config::{ActionBounds, EncoderKind, Td3Params};
use crate::error::Result;
use crate::linear::LinearOp;
use crate::lstm::LstmSeqOp;

/// Whether a forward pass records the autograd graph through the parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum GradMode {
    /// Parameters take part in autograd (training pass).
    Track,
    /// Parameters are constants: no graph through them (targets, acting, frozen branches).
    Detached,
}

fn param(v: &Var, mode: GradMode) -> Tensor {
    match mode {
        GradMode::Track => v.as_tensor().clone(),
        GradMode::Detached => v.as_detached_tensor(),
    }
}

/// Creates a `U(-bound, bound)` parameter from `rng` and registers it in `vm` as `name`.
///
/// # Errors
/// [`Td3Error::InvalidParameter`](crate::Td3Error::InvalidParameter) unless `bound` is
/// finite and `>= 0`, or when the shape has more than `2^28` entries.
pub(crate) fn uniform_var(
    vm: &VarMap,
    name: &str,
    shape: &[usize],
    bound: f32,
    rng: &mut ChaCha8Rng,
) -> Result<Var> {
    if !(bound.is_finite() && bound >= 0.0) {
        return Err(crate::Td3Error::InvalidParameter {
            field: "bound",
            value: bound.to_string(),
            expected: "finite and >= 0",
        });
    }
    let n = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .filter(|&n| n <= 1 << 28)
        .ok_or_else(|| crate::Td3Error::InvalidParameter {
            field: "shape",
            value: format!("{shape:?}"),
            expected: "at most 2^28 entries",
        })?;
    let data = rl_core::uniform_init(n, bound, rng);
    let var = Var::from_tensor(&Tensor::from_vec(data, shape, &Device::Cpu)?)?;
    vm.data()
        .lock()
        // A poisoned lock only means another thread panicked; the map itself is intact.
        .unwrap_or_else(|e| e.into_inner())
        .insert(name.to_string(), var.clone());
    Ok(var)
}

/// A fully connected layer `y = x W^T + b` (`W`: `[out, in]`, PyTorch layout).
#[derive(Clone, Debug)]
pub(crate) struct Linear {
    w: Var,
    b: Var,
}

impl Linear {
    /// Registers `{name}.weight` and `{name}.bias`.
    pub fn new(
        vm: &VarMap,
        name: &str,
        fan_in: usize,
        fan_out: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        Self::with_bound(
            vm,
            name,
            fan_in,
            fan_out,
            rl_core::fan_in_bound(fan_in),
            rng,
        )
    }

    /// As [`Linear::new`], with weights and bias drawn from `U(-bound, bound)` (the same
    /// number of draws, so later layers get the same initial weights whatever the bound).
    ///
    /// # Errors
    /// [`Td3Error::InvalidParameter`](crate::Td3Error::InvalidParameter) for a zero
    /// `fan_in` or `fan_out`, or a bound [`uniform_var`] refuses.
    pub fn with_bound(
        vm: &VarMap,
        name: &str,
        fan_in: usize,
        fan_out: usize,
        bound: f32,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        for (field, v) in [("fan_in", fan_in), ("fan_out", fan_out)] {
            if v == 0 {
                return Err(crate::Td3Error::InvalidParameter {
                    field,
                    value: v.to_string(),
                    expected: ">= 1",
                });
            }
        }
        let w = uniform_var(
            vm,
            &format!("{name}.weight"),
            &[fan_out, fan_in],
            bound,
            rng,
        )?;
        let b = uniform_var(vm, &format!("{name}.bias"), &[fan_out], bound, rng)?;
        Ok(Self { w, b })
    }
    /// Applies the layer to `x` `[N, in]`.
    pub fn forward(&self, x: &Tensor, mode: GradMode) -> Result<Tensor> {
        self.apply(x, mode, false)
    }
    /// `x W^T + b`, followed by a ReLU if `relu`, as one fused op ([`LinearOp`]).
    fn apply(&self, x: &Tensor, mode: GradMode, relu: bool) -> Result<Tensor> {
        let (w, b) = (param(&self.w, mode), param(&self.b, mode));
        Ok(x.contiguous()?.apply_op3(&w, &b, LinearOp { relu })?)
    }
}

fn mlp(x: &Tensor, layers: &[Linear], mode: GradMode) -> Result<Tensor> {
    let mut x = x.clone();
    for l in layers {
        x = l.apply(&x, mode, true)?;
    }
    Ok(x)
}

/// How a batch of histories is packed into one matrix without padding: sample `b`'s pairs,
/// oldest first, are rows `offsets()[b] .. offsets()[b] + rows()[b]`.
///
/// An empty history keeps one all-zero placeholder row (`rows()[b] = max(len, 1)`), so the
/// LSTM reads its output on the zero pair as LSTM-TD3 does; encoders that do not want it use
/// [`Packing::lengths`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Packing {
    lengths: Vec<usize>,
    offsets: Vec<usize>,
    rows: Vec<usize>,
    window: usize,
    total: usize,
}

impl Packing {
    /// The packing of histories with the given valid lengths (each clamped to `window`).
    pub fn new(lengths: &[usize], window: usize) -> Self {
        let lengths: Vec<usize> = lengths.iter().map(|&l| l.min(window)).collect();
        let rows: Vec<usize> = lengths.iter().map(|&l| l.max(1)).collect();
        let mut offsets = Vec::with_capacity(rows.len());
        let mut total = 0;
        for &r in &rows {
            offsets.push(total);
            total += r;
        }
        Self {
            lengths,
            offsets,
            rows,
            window,
            total,
        }
    }
    /// Valid pairs per sample.
    pub fn lengths(&self) -> &[usize] {
        &self.lengths
    }
    /// First packed row of each sample.
    pub fn offsets(&self) -> &[usize] {
        &self.offsets
    }
    /// Packed rows per sample (`max(len, 1)`).
    pub fn rows(&self) -> &[usize] {
        &self.rows
    }
    /// The history length `l` the windows were cut to.
    pub fn window(&self) -> usize {
        self.window
    }
    /// Number of samples.
    pub fn batch_size(&self) -> usize {
        self.rows.len()
    }
    /// Total packed rows.
    pub fn total_rows(&self) -> usize {
        self.total
    }
    /// Packs left-aligned zero-padded windows `[B, window, d]` into `[total_rows, d]`.
    pub fn pack(&self, padded: &[f32], d: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.total * d);
        for (b, &r) in self.rows.iter().enumerate() {
            let start = b * self.window * d;
            // A placeholder row of an empty window (window 0 included) is zeros.
            match padded.get(start..start + r * d) {
                Some(src) => out.extend_from_slice(src),
                None => out.extend(std::iter::repeat_n(0.0, r * d)),
            }
        }
        out
    }
}

/// How a batch of whole episodes is laid out for one recurrent pass per episode
/// ([`crate::Batching::Episodes`]).
///
/// The `N` transitions are ordered episode after episode; the pair matrix has `N + 1` rows:
/// the pairs `(o_t, a_t)` of every transition, then one all-zero row. The packing holds each
/// episode as one sequence plus that zero row as an empty history, so after one pass
///
/// * the encoding of `h_{t+1}` (pairs `0..=t` of the episode) is prefix row `offset + t`,
///   i.e. row `k` for transition `k`;
/// * the encoding of `h_t` is row `k - 1` for `t > 0` and the empty-history row `N` (the
///   zero pair, exactly as [`Packing`] encodes an empty window) for `t = 0`.
#[derive(Debug)]
pub(crate) struct EpisodeLayout {
    pub(crate) packing: Packing,
    /// `[N]` prefix row holding the encoding of `h_t` of each transition.
    pub(crate) cur_rows: Tensor,
    /// Transitions `N`.
    pub(crate) transitions: usize,
}

impl EpisodeLayout {
    /// The layout of episodes with the given lengths (each `>= 1` and `<= window`).
    pub(crate) fn new(episode_len: &[usize], window: usize) -> Result<Self> {
        let n: usize = episode_len.iter().sum();
        let mut lengths = episode_len.to_vec();
        lengths.push(0);
        let packing = Packing::new(&lengths, window);
        let mut cur = Vec::with_capacity(n);
        for (&len, &off) in episode_len.iter().zip(packing.offsets()) {
            for t in 0..len {
                cur.push((if t == 0 { n } else { off + t - 1 }) as u32);
            }
        }
        Ok(Self {
            packing,
            cur_rows: Tensor::from_vec(cur, n, &Device::Cpu)?,
            transitions: n,
        })
    }
}

/// Summarises a batch of histories into one feature vector each.
///
/// `x` is the packed matrix `[packing.total_rows(), in]` of the pairs after the pre-encoder
/// layers. Implementations register their parameters in a [`VarMap`] at construction and
/// must be deterministic.
pub(crate) trait HistoryEncoder: Send + Sync + std::fmt::Debug {
    /// Width of the encoding.
    fn output_dim(&self) -> usize;
    /// Encodes `x` into `[packing.batch_size(), output_dim]`.
    fn encode(&self, x: &Tensor, packing: &Packing, mode: GradMode) -> Result<Tensor>;
    /// Encodes every prefix of every packed sequence at once, if the encoder can do so in
    /// one pass: row `packing.offsets()[b] + s` of the result `[packing.total_rows(),
    /// output_dim]` must equal what [`HistoryEncoder::encode`] returns for sample `b` cut to
    /// its first `s + 1` rows (row `offsets()[b]` of an empty sample encodes the empty
    /// history). This is what [`crate::Batching::Episodes`] uses. The default returns
    /// `Ok(None)`: not supported.
    fn encode_prefixes(
        &self,
        x: &Tensor,
        packing: &Packing,
        mode: GradMode,
    ) -> Result<Option<Tensor>> {
        let _ = (x, packing, mode);
        Ok(None)
    }
}

/// Single-layer LSTM (PyTorch names `weight_ih_l0`, `weight_hh_l0`, `bias_ih_l0`, `bias_hh_l0`,
/// gate order i, f, g, o) read at step `max(len, 1) - 1`: an empty history reads the output of
/// the first step on the padded input, as in LSTM-TD3.
#[derive(Clone, Debug)]
pub(crate) struct LstmEncoder {
    hidden: usize,
    w_ih: Var,
    w_hh: Var,
    b_ih: Var,
    b_hh: Var,
}

impl LstmEncoder {
    /// Registers `{name}.weight_ih_l0` etc.
    pub fn new(
        vm: &VarMap,
        name: &str,
        input: usize,
        hidden: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let k = 1.0 / (hidden as f32).sqrt();
        let g = 4 * hidden;
        Ok(Self {
            hidden,
            w_ih: uniform_var(vm, &format!("{name}.weight_ih_l0"), &[g, input], k, rng)?,
            w_hh: uniform_var(vm, &format!("{name}.weight_hh_l0"), &[g, hidden], k, rng)?,
            b_ih: uniform_var(vm, &format!("{name}.bias_ih_l0"), &[g], k, rng)?,
            b_hh: uniform_var(vm, &format!("{name}.bias_hh_l0"), &[g], k, rng)?,
        })
    }

    fn run(&self, x: &Tensor, packing: &Packing, mode: GradMode, all: bool) -> Result<Tensor> {
        let bias = (param(&self.b_ih, mode) + param(&self.b_hh, mode))?;
        // `W_hh` and `b` end to end in one vector (two block copies): the op takes three
        // tensors, and this keeps the input projection inside it (one product over every
        // valid step, written straight into the gates).
        let wb = Tensor::cat(&[&param(&self.w_hh, mode).flatten_all()?, &bias], 0)?;
        let op = LstmSeqOp::new(
            self.hidden,
            packing.offsets(),
            packing.rows(),
            mode == GradMode::Track,
        );
        let op = if all { op.all_steps() } else { op };
        Ok(x.contiguous()?
            .apply_op3(&param(&self.w_ih, mode), &wb, op)?)
    }
}

impl HistoryEncoder for LstmEncoder {
    fn output_dim(&self) -> usize {
        self.hidden
    }
    fn encode(&self, x: &Tensor, packing: &Packing, mode: GradMode) -> Result<Tensor> {
        self.run(x, packing, mode, false)
    }
    /// The LSTM's hidden state after every step: the state after `s + 1` inputs is exactly
    /// the encoding of a window of those `s + 1` pairs, since each window starts from the
    /// zero state.
    fn encode_prefixes(
        &self,
        x: &Tensor,
        packing: &Packing,
        mode: GradMode,
    ) -> Result<Option<Tensor>> {
        Ok(Some(self.run(x, packing, mode, true)?))
    }
}

/// `Linear + ReLU` over the whole window, right-aligned (most recent pair in the last slot,
/// exact zeros for missing pairs). No recurrence: cheaper than the LSTM, fixed window.
#[derive(Clone, Debug)]
pub(crate) struct MlpEncoder {
    window: usize,
    layer: Linear,
    hidden: usize,
}

impl MlpEncoder {
    /// Registers `{name}.weight` / `{name}.bias` of shape `[hidden, window * input]`.
    pub fn new(
        vm: &VarMap,
        name: &str,
        input: usize,
        window: usize,
        hidden: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        Ok(Self {
            window,
            layer: Linear::new(vm, name, window * input, hidden, rng)?,
            hidden,
        })
    }
}

impl HistoryEncoder for MlpEncoder {
    fn output_dim(&self) -> usize {
        self.hidden
    }
    fn encode(&self, x: &Tensor, packing: &Packing, mode: GradMode) -> Result<Tensor> {
        let (n, i) = x.dims2()?;
        let t = self.window;
        if packing.window() != t || packing.total_rows() != n {
            return Err(candle_core::Error::Msg(format!(
                "mlp encoder: window {t}, got packing of window {} with {} rows for {n}",
                packing.window(),
                packing.total_rows()
            ))
            .into());
        }
        let b = packing.batch_size();
        // Slot j of sample r takes its pair j - (t - len) or the appended zero row.
        let zero_row = n as u32;
        let mut idx = Vec::with_capacity(b * t);
        for (&len, &off) in packing.lengths().iter().zip(packing.offsets()) {
            for j in 0..t {
                idx.push(if j + len >= t {
                    (off + j + len - t) as u32
                } else {
                    zero_row
                });
            }
        }
        let idx = Tensor::from_vec(idx, b * t, &Device::Cpu)?;
        let zeros = Tensor::zeros((1, i), DType::F32, &Device::Cpu)?;
        let flat = Tensor::cat(&[x, &zeros], 0)?;
        let win = flat.index_select(&idx, 0)?.reshape((b, t * i))?;
        self.layer.apply(&win, mode, true)
    }
}

/// Builds the encoder selected by `kind` under `name`.
pub(crate) fn build_encoder(
    kind: EncoderKind,
    vm: &VarMap,
    name: &str,
    input: usize,
    window: usize,
    hidden: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Box<dyn HistoryEncoder>> {
    Ok(match kind {
        EncoderKind::Lstm => Box::new(LstmEncoder::new(
            vm,
            &format!("{name}.lstm"),
            input,
            hidden,
            rng,
        )?),
        EncoderKind::Mlp => Box::new(MlpEncoder::new(
            vm,
            &format!("{name}.mlp_enc"),
            input,
            window,
            hidden,
            rng,
        )?),
    })
}

/// Output map of the actor: `tanh` scaled affinely onto the bounds.
#[derive(Clone, Debug)]
struct Squash {
    mid: Tensor,
    half: Tensor,
}

/// An actor `mu(o, h)` or a critic `Q(o, a, h)` with the LSTM-TD3 layout.
#[derive(Debug)]
pub(crate) struct Net {
    mem_pre: Vec<Linear>,
    encoder: Option<Box<dyn HistoryEncoder>>,
    mem_after: Vec<Linear>,
    cur: Vec<Linear>,
    comb: Vec<Linear>,
    out: Linear,
    squash: Option<Squash>,
}

/// Whether a [`Net`] is an actor or a critic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Role {
    Actor,
    Critic,
}

fn chain(
    vm: &VarMap,
    name: &str,
    input: usize,
    widths: &[usize],
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<Linear>, usize)> {
    let mut layers = Vec::with_capacity(widths.len());
    let mut d = input;
    for (k, &w) in widths.iter().enumerate() {
        layers.push(Linear::new(vm, &format!("{name}.{k}"), d, w, rng)?);
        d = w;
    }
    Ok((layers, d))
}

/// Number of parameters of one network (actor or critic), computed without overflow.
pub(crate) fn param_count(p: &Td3Params, obs_dim: usize, act_dim: usize, role: Role) -> u128 {
    let chain = |input: u128, widths: &[usize]| {
        let mut n = 0u128;
        let mut d = input;
        for &w in widths {
            n += (d + 1) * w as u128;
            d = w as u128;
        }
        (n, d)
    };
    let (od, ad, h) = (obs_dim as u128, act_dim as u128, p.hidden as u128);
    let (mut n, mut mem) = (0, 0);
    if p.history_len > 0 {
        let (pre, d) = chain(od + ad, &p.mem_pre_layers);
        let enc = match p.encoder {
            EncoderKind::Lstm => 4 * h * (d + h + 2),
            EncoderKind::Mlp => (d * p.history_len as u128 + 1) * h,
        };
        let (after, d) = chain(h, &p.mem_after_layers);
        n += pre + enc + after;
        mem = d;
    }
    let cur_in = match role {
        Role::Actor => od,
        Role::Critic => od + ad,
    };
    let (cur, d) = chain(cur_in, &p.cur_layers);
    let (comb, d) = chain(mem + d, &p.comb_layers);
    let out = match role {
        Role::Actor => ad,
        Role::Critic => 1,
    };
    n + cur + comb + (d + 1) * out
}

impl Net {
    /// Builds a network named `name` (`actor`, `critic1`, ...) with parameters in `vm`.
    pub(crate) fn new(
        vm: &VarMap,
        name: &str,
        role: Role,
        p: &Td3Params,
        obs_dim: usize,
        bounds: &ActionBounds,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let act_dim = bounds.dim();
        let l = p.history_len;
        let (mem_pre, mem_after, encoder, mem_dim) = if l > 0 {
            let (pre, d) = chain(
                vm,
                &format!("{name}.mem_pre"),
                obs_dim + act_dim,
                &p.mem_pre_layers,
                rng,
            )?;
            let enc = build_encoder(p.encoder, vm, name, d, l, p.hidden, rng)?;
            let (after, d) = chain(
                vm,
                &format!("{name}.mem_after"),
                enc.output_dim(),
                &p.mem_after_layers,
                rng,
            )?;
            (pre, after, Some(enc), d)
        } else {
            (vec![], vec![], None, 0)
        };
        let cur_in = match role {
            Role::Actor => obs_dim,
            Role::Critic => obs_dim + act_dim,
        };
        let (cur, cur_dim) = chain(vm, &format!("{name}.cur"), cur_in, &p.cur_layers, rng)?;
        let (comb, comb_dim) = chain(
            vm,
            &format!("{name}.comb"),
            mem_dim + cur_dim,
            &p.comb_layers,
            rng,
        )?;
        let out_dim = match role {
            Role::Actor => act_dim,
            Role::Critic => 1,
        };
        let out_name = format!("{name}.out");
        let out = if role == Role::Actor && p.actor_out_init > 0.0 {
            Linear::with_bound(
                vm,
                &out_name,
                comb_dim,
                out_dim,
                p.actor_out_init as f32,
                rng,
            )?
        } else {
            Linear::new(vm, &out_name, comb_dim, out_dim, rng)?
        };
        let squash = match role {
            Role::Actor => {
                let mid: Vec<f32> = bounds
                    .low
                    .iter()
                    .zip(&bounds.high)
                    .map(|(l, h)| 0.5 * (l + h))
                    .collect();
                let half: Vec<f32> = bounds
                    .low
                    .iter()
                    .zip(&bounds.high)
                    .map(|(l, h)| 0.5 * (h - l))
                    .collect();
                Some(Squash {
                    mid: Tensor::from_vec(mid, (1, act_dim), &Device::Cpu)?,
                    half: Tensor::from_vec(half, (1, act_dim), &Device::Cpu)?,
                })
            }
            Role::Critic => None,
        };
        Ok(Self {
            mem_pre,
            encoder,
            mem_after,
            cur,
            comb,
            out,
            squash,
        })
    }

    /// Memory-branch features `[B, m]` of packed histories `pairs` `[N, D]`, or `None` for
    /// `l = 0`.
    pub(crate) fn memory(
        &self,
        pairs: &Tensor,
        packing: &Packing,
        mode: GradMode,
    ) -> Result<Option<Tensor>> {
        let Some(enc) = &self.encoder else {
            return Ok(None);
        };
        let x = mlp(pairs, &self.mem_pre, mode)?;
        let e = enc.encode(&x, packing, mode)?;
        Ok(Some(mlp(&e, &self.mem_after, mode)?))
    }

    /// Memory-branch features of `h_t` and of `h_{t+1}` (each `[N, m]`) for every transition
    /// of an episode batch, from one encoder pass over the pairs `[N + 1, D]` laid out by
    /// `layout`; `None` for `l = 0`. Fails if the encoder cannot encode prefixes.
    pub(crate) fn episode_memory(
        &self,
        pairs: &Tensor,
        layout: &EpisodeLayout,
        mode: GradMode,
    ) -> Result<Option<(Tensor, Tensor)>> {
        let Some(enc) = &self.encoder else {
            return Ok(None);
        };
        let x = mlp(pairs, &self.mem_pre, mode)?;
        let Some(e) = enc.encode_prefixes(&x, &layout.packing, mode)? else {
            return Err(crate::Td3Error::InvalidParameter {
                field: "batching",
                value: "episodes".into(),
                expected: "a history encoder that encodes prefixes (Lstm)",
            });
        };
        // The layers after the encoder act row by row: apply them once per prefix.
        let z = mlp(&e, &self.mem_after, mode)?;
        let cur = z.index_select(&layout.cur_rows, 0)?;
        let next = z.narrow(0, 0, layout.transitions)?;
        Ok(Some((cur, next)))
    }

    /// Current branch + combination: the actor's action `[B, act]` (pass `act = None`) or the
    /// critic's value `[B]`.
    pub(crate) fn head(
        &self,
        obs: &Tensor,
        act: Option<&Tensor>,
        mem: Option<&Tensor>,
        mode: GradMode,
    ) -> Result<Tensor> {
        let cur_in = match act {
            Some(a) => Tensor::cat(&[obs, a], 1)?,
            None => obs.clone(),
        };
        let cur = mlp(&cur_in, &self.cur, mode)?;
        let z = match mem {
            Some(m) => Tensor::cat(&[m, &cur], 1)?,
            None => cur,
        };
        let y = self.out.forward(&mlp(&z, &self.comb, mode)?, mode)?;
        match &self.squash {
            Some(s) => Ok(y.tanh()?.broadcast_mul(&s.half)?.broadcast_add(&s.mid)?),
            None => Ok(y.squeeze(D::Minus1)?),
        }
    }

    /// An actor's action `a` rescaled to `u = (a - mid) / half` in `[-1, 1]` (the inverse of
    /// its output map); `None` for a critic.
    pub(crate) fn unit_action(&self, a: &Tensor) -> Result<Option<Tensor>> {
        match &self.squash {
            Some(s) => Ok(Some(a.broadcast_sub(&s.mid)?.broadcast_div(&s.half)?)),
            None => Ok(None),
        }
    }

    /// Full forward pass.
    pub(crate) fn forward(
        &self,
        obs: &Tensor,
        act: Option<&Tensor>,
        pairs: &Tensor,
        packing: &Packing,
        mode: GradMode,
    ) -> Result<Tensor> {
        let mem = self.memory(pairs, packing, mode)?;
        self.head(obs, act, mem.as_ref(), mode)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn bad_bounds_and_empty_layers_are_typed_errors() {
        let vm = VarMap::new();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for bound in [-1.0, f32::NAN, f32::INFINITY] {
            assert!(
                uniform_var(&vm, "w", &[2, 2], bound, &mut rng).is_err(),
                "{bound}"
            );
        }
        assert!(uniform_var(&vm, "w", &[1 << 20, 1 << 20], 0.1, &mut rng).is_err());
        assert!(uniform_var(&vm, "w", &[usize::MAX, 2], 0.1, &mut rng).is_err());
        assert!(Linear::new(&vm, "l", 3, 0, &mut rng).is_err());
        assert!(Linear::new(&vm, "l", 0, 3, &mut rng).is_err());
        let zero = uniform_var(&vm, "z", &[3], 0.0, &mut rng).unwrap();
        assert_eq!(zero.to_vec1::<f32>().unwrap(), vec![0.0; 3]);
        assert!(Linear::new(&vm, "ok", 3, 2, &mut rng).is_ok());
    }

    #[test]
    fn packing_drops_padding_and_keeps_a_placeholder_for_empty_histories() {
        let p = Packing::new(&[2, 0, 3, 5], 3);
        assert_eq!(p.lengths(), &[2, 0, 3, 3]);
        assert_eq!(p.rows(), &[2, 1, 3, 3]);
        assert_eq!(p.offsets(), &[0, 2, 3, 6]);
        assert_eq!(p.total_rows(), 9);
        // d = 1: window rows hold 10 * sample + step, padding is zero.
        let padded = [
            0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 20.0, 21.0, 22.0, 30.0, 31.0, 32.0,
        ];
        assert_eq!(
            p.pack(&padded, 1),
            vec![0.0, 1.0, 0.0, 20.0, 21.0, 22.0, 30.0, 31.0, 32.0]
        );
        let none = Packing::new(&[0, 0], 0);
        assert_eq!(none.pack(&[], 2), vec![0.0; 4]);
    }

    /// The MLP encoder sees the window right-aligned: the same recent pairs give the same
    /// encoding whatever the history length, and missing pairs are exact zeros.
    #[test]
    fn mlp_encoder_right_aligns_the_window() {
        let vm = VarMap::new();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let enc = MlpEncoder::new(&vm, "e", 1, 3, 4, &mut rng).unwrap();
        let w = vm.data().lock().unwrap()["e.weight"]
            .as_tensor()
            .to_vec2::<f32>()
            .unwrap();
        let b = vm.data().lock().unwrap()["e.bias"]
            .as_tensor()
            .to_vec1::<f32>()
            .unwrap();
        // Sample 0: pairs [5, 7] (length 2); sample 1: empty.
        let p = Packing::new(&[2, 0], 3);
        let x = Tensor::from_vec(vec![5.0f32, 7.0, 0.0], (3, 1), &Device::Cpu).unwrap();
        let y = enc
            .encode(&x, &p, GradMode::Detached)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        for u in 0..4 {
            let e0 = (w[u][1] * 5.0 + w[u][2] * 7.0 + b[u]).max(0.0);
            assert!((y[0][u] - e0).abs() < 1e-5);
            assert!((y[1][u] - b[u].max(0.0)).abs() < 1e-6);
        }
        assert_eq!(enc.output_dim(), 4);
        assert!(
            enc.encode(&x, &Packing::new(&[2, 0], 4), GradMode::Detached)
                .is_err()
        );
    }

    #[test]
    fn public_types_are_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<crate::Agent>();
        check::<crate::Policy>();
        check::<crate::ReplayBuffer>();
        check::<Box<dyn HistoryEncoder>>();
    }
}
