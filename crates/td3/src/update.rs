//! The TD3 update: TD targets, the twin critic step, the delayed actor step and Polyak
//! averaging.

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use rand_distr::{Distribution, Normal};

use crate::agent::{Agent, UpdateStats};
use crate::batching::{BatchTensors, Hist};
use crate::buffer::{Batch, EpisodeBatch};
use crate::error::{Result, Td3Error, check_len};
use crate::nets::{GradMode, Net};

/// Runs `a` and `b`, on two threads when `threads >= 2`; a panic in either is resumed.
fn join<A: Send, B: Send>(
    threads: usize,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if threads < 2 {
        return (a(), b());
    }
    std::thread::scope(|s| {
        let other = s.spawn(b);
        let first = a();
        let second = other
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (first, second)
    })
}

/// `y = r + gamma (1 - terminated) min(q1, q2)`, the clipped double-Q backup.
pub(crate) fn clipped_double_q_backup(
    reward: &Tensor,
    terminated: &Tensor,
    q1: &Tensor,
    q2: &Tensor,
    gamma: f64,
) -> Result<Tensor> {
    let not_done = terminated.affine(-1.0, 1.0)?;
    Ok((reward + (q1.minimum(q2)? * not_done)?.affine(gamma, 0.0)?)?.detach())
}

/// The `n`-step targets of an episode batch (see [`Td3Params::n_step`]): `reward`,
/// `terminated` and the bootstrap values `v` (`min(Q'_1, Q'_2)` at each transition's next
/// step) are per transition, episode after episode, with the episodes' lengths in
/// `segments`. Sums run in `f64`.
pub(crate) fn n_step_targets(
    reward: &[f32],
    terminated: &[f32],
    v: &[f32],
    segments: &[usize],
    gamma: f64,
    n: usize,
) -> Vec<f32> {
    let mut y = Vec::with_capacity(reward.len());
    let mut start = 0;
    for &len in segments {
        for t in 0..len {
            let m = n.min(len - t);
            let (mut sum, mut discount) = (0.0f64, 1.0f64);
            for j in 0..m {
                sum += discount * f64::from(reward[start + t + j]);
                discount *= gamma;
            }
            let last = start + t + m - 1;
            sum += discount * (1.0 - f64::from(terminated[last])) * f64::from(v[last]);
            y.push(sum as f32);
        }
        start += len;
    }
    y
}

/// Target policy smoothing: `clip(a + clip(noise, -c, c), low, high)`.
pub(crate) fn smooth_action(
    a: &Tensor,
    noise: &Tensor,
    clip: f64,
    low: &Tensor,
    high: &Tensor,
) -> Result<Tensor> {
    let n = noise.clamp(-clip as f32, clip as f32)?;
    Ok((a + n)?.broadcast_maximum(low)?.broadcast_minimum(high)?)
}

/// `target <- rho target + (1 - rho) online` on the target's storage, bit for bit what
/// `target.affine(rho, 0) + online.affine(1 - rho, 0)` gives.
pub(crate) struct PolyakOp {
    pub(crate) rho: f32,
    pub(crate) one_minus_rho: f32,
}

impl candle_core::InplaceOp2 for PolyakOp {
    fn name(&self) -> &'static str {
        "polyak"
    }

    fn cpu_fwd(
        &self,
        t: &mut candle_core::CpuStorage,
        tl: &candle_core::Layout,
        o: &candle_core::CpuStorage,
        ol: &candle_core::Layout,
    ) -> candle_core::Result<()> {
        let (Some((t0, t1)), Some((o0, o1))) = (tl.contiguous_offsets(), ol.contiguous_offsets())
        else {
            candle_core::bail!("polyak: variables must be contiguous");
        };
        let candle_core::CpuStorage::F32(t) = t else {
            candle_core::bail!("polyak: variables must be f32");
        };
        let o = &o.as_slice::<f32>()?[o0..o1];
        let t = &mut t[t0..t1];
        if t.len() != o.len() {
            candle_core::bail!("polyak: target and online variables differ in size");
        }
        crate::kernels::polyak(t, o, self.rho, self.one_minus_rho);
        Ok(())
    }
}

impl Agent {
    /// The TD target `y` for a batch, with the given smoothing noise `[B * act_dim]`
    /// (before clipping). No autograd.
    pub(crate) fn td_target(
        &self,
        t: &BatchTensors,
        noise: &Tensor,
        episodes: Option<&EpisodeBatch>,
    ) -> Result<Tensor> {
        let p = self.config.params();
        let [ta, tq1, tq2] = &self.targets;
        let det = GradMode::Detached;
        let m = t.memory(ta, Hist::Next, det)?;
        let a2 = ta.head(&t.next_obs, None, m.as_ref(), det)?;
        let a2 = smooth_action(&a2, noise, p.noise_clip, &self.low, &self.high)?;
        let target_q = |net: &Net| -> Result<Tensor> {
            let m = t.memory(net, Hist::Next, det)?;
            net.head(&t.next_obs, Some(&a2), m.as_ref(), det)
        };
        let (q1, q2) = join(p.threads, || target_q(tq1), || target_q(tq2));
        let (q1, q2) = (q1?, q2?);
        match episodes {
            Some(eb) if p.n_step > 1 => {
                let v = q1.minimum(&q2)?.flatten_all()?.to_vec1::<f32>()?;
                let y = n_step_targets(
                    &eb.transitions.reward,
                    &eb.transitions.terminated,
                    &v,
                    &eb.episode_len,
                    p.gamma,
                    p.n_step,
                );
                Ok(Tensor::from_vec(y, q1.shape(), &Device::Cpu)?)
            }
            _ => clipped_double_q_backup(&t.reward, &t.terminated, &q1, &q2, p.gamma),
        }
    }

    /// The update of [`Agent::update`] on a given window batch (test hook).
    pub(crate) fn update_on_windows(&mut self, batch: &Batch) -> Result<UpdateStats> {
        check_len(
            "batch history length",
            self.config.history_len(),
            batch.history_len,
        )?;
        self.update_on(|| BatchTensors::new(batch), batch.size, None)
    }

    /// The update of [`Agent::update`] on a given episode batch (test hook).
    pub(crate) fn update_on_episodes(&mut self, batch: &EpisodeBatch) -> Result<UpdateStats> {
        let l = self.config.history_len();
        self.update_on(
            || BatchTensors::episodes(batch, l),
            batch.transitions.size,
            Some(batch),
        )
    }

    /// Draws the smoothing noise for `size` transitions, then builds the batch tensors and
    /// runs the TD3 steps on them.
    fn update_on(
        &mut self,
        tensors: impl FnOnce() -> Result<BatchTensors>,
        size: usize,
        episodes: Option<&EpisodeBatch>,
    ) -> Result<UpdateStats> {
        let p = self.config.params().clone();
        let idx = self.updates;
        let normal = Normal::new(0.0, p.target_noise).map_err(|_| Td3Error::InvalidParameter {
            field: "target_noise",
            value: p.target_noise.to_string(),
            expected: "finite and >= 0",
        })?;
        let noise: Vec<f32> = (0..size * self.act_dim())
            .map(|_| normal.sample(&mut self.rng) as f32)
            .collect();
        let noise = Tensor::from_vec(noise, (size, self.act_dim()), &Device::Cpu)?;
        let t = tensors()?;
        check_len("batch size", size, t.size)?;
        let y = self.td_target(&t, &noise, episodes)?;

        let [actor, q1n, q2n] = &self.nets;
        let track = GradMode::Track;
        // Each critic's loss and gradients on its own: the critics share no weights, so the
        // gradients of `L_1 + L_2` are those of `L_1` for the first and of `L_2` for the
        // second, bit for bit, and the two can run side by side.
        let critic = |net: &Net| -> Result<(Tensor, Tensor, GradStore)> {
            let m = t.memory(net, Hist::Current, track)?;
            let q = net.head(&t.obs, Some(&t.action), m.as_ref(), track)?;
            let l = (&q - &y)?.sqr()?.mean_all()?;
            let g = l.backward()?;
            Ok((q, l, g))
        };
        let (c1, c2) = join(p.threads, || critic(q1n), || critic(q2n));
        let ((q1, l1, g1), (_, l2, g2)) = (c1?, c2?);
        let loss = (l1 + l2)?;
        let critic_loss = loss.to_scalar::<f32>()?;
        if !critic_loss.is_finite() {
            return Err(Td3Error::NonFiniteLoss {
                which: "critic",
                update_index: idx,
            });
        }
        let q_mean = q1.mean_all()?.to_scalar::<f32>()?;
        self.critic_opt.step_on(&[&g1, &g2])?;

        let mut actor_loss = None;
        if idx.is_multiple_of(p.policy_delay as u64) {
            // The critic is a fixed function here: its memory branch runs without autograd and
            // its other weights are constants, so gradients reach only the actor.
            let mem_q = t.memory(q1n, Hist::Current, GradMode::Detached)?;
            let mem_a = t.memory(actor, Hist::Current, track)?;
            let a = actor.head(&t.obs, None, mem_a.as_ref(), track)?;
            let q = q1n.head(&t.obs, Some(&a), mem_q.as_ref(), GradMode::Detached)?;
            let mut loss = q.mean_all()?.neg()?;
            // u in [-1, 1]: the penalty is scale-free across dimensions.
            if p.action_penalty > 0.0
                && let Some(u) = actor.unit_action(&a)?
            {
                let excess = if p.action_penalty_deadzone > 0.0 {
                    (u.abs()? - p.action_penalty_deadzone)?.relu()?
                } else {
                    // The plain penalty keeps its exact arithmetic (and so old runs' numbers).
                    u
                };
                loss = (loss + (excess.sqr()?.mean_all()? * p.action_penalty)?)?;
            }
            let v = loss.to_scalar::<f32>()?;
            if !v.is_finite() {
                return Err(Td3Error::NonFiniteLoss {
                    which: "actor",
                    update_index: idx,
                });
            }
            let grads = loss.backward()?;
            self.actor_opt.step(&grads)?;
            self.soft_update(p.polyak, "")?;
            actor_loss = Some(v);
        }
        self.updates += 1;
        Ok(UpdateStats {
            critic_loss,
            actor_loss,
            q_mean,
            update_index: idx,
        })
    }
}
