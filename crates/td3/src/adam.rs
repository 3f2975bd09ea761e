//! Adam (Kingma & Ba) over a fixed, name-sorted set of candle [`Var`]s, with its state exposed
//! so checkpoints can save and restore it exactly. With zero weight decay this is the update
//! of candle's `AdamW` and PyTorch's `Adam`:
//! `m <- b1 m + (1 - b1) g`, `v <- b2 v + (1 - b2) g^2`,
//! `theta <- theta - lr (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)`.

use std::cell::RefCell;

use candle_core::{CpuStorage, InplaceOp2, Layout, Var, backprop::GradStore};

use crate::error::Result;
use crate::kernels::{self, AdamStep};

/// Adam hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct AdamParams {
    pub(crate) lr: f64,
    pub(crate) beta1: f64,
    pub(crate) beta2: f64,
    pub(crate) eps: f64,
    /// Decoupled (AdamW) weight decay; 0 gives plain Adam.
    pub(crate) weight_decay: f64,
}

#[derive(Debug)]
pub(crate) struct Adam {
    p: AdamParams,
    /// `(name, var)` sorted by name: a fixed order independent of `HashMap` iteration.
    pub(crate) vars: Vec<(String, Var)>,
    pub(crate) m: Vec<Vec<f32>>,
    pub(crate) v: Vec<Vec<f32>>,
    pub(crate) step: u64,
}

impl Adam {
    pub(crate) fn new(mut vars: Vec<(String, Var)>, p: AdamParams) -> Self {
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m: Vec<Vec<f32>> = vars
            .iter()
            .map(|(_, v)| vec![0.0; v.elem_count()])
            .collect();
        let v = m.clone();
        Self {
            p,
            vars,
            m,
            v,
            step: 0,
        }
    }

    /// The step size in use.
    pub(crate) fn lr(&self) -> f64 {
        self.p.lr
    }

    /// Changes the step size (a schedule); moments and step count are kept.
    pub(crate) fn set_lr(&mut self, lr: f64) {
        self.p.lr = lr;
    }

    /// One step on the gradients in `grads`; variables without a gradient are left alone.
    pub(crate) fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_on(&[grads])
    }

    /// [`Adam::step`] with each variable's gradient taken from the first store that has one
    /// (the twin critics' separate backward passes).
    pub(crate) fn step_on(&mut self, stores: &[&GradStore]) -> Result<()> {
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.p.beta1.powi(t);
        let bc2 = 1.0 - self.p.beta2.powi(t);
        let (b1, b2) = (self.p.beta1 as f32, self.p.beta2 as f32);
        let step_size = (self.p.lr / bc1) as f32;
        let inv_sqrt_bc2 = (1.0 / bc2.sqrt()) as f32;
        let eps = self.p.eps as f32;
        // Decoupled decay (Loshchilov & Hutter): applied to the weights, not the gradient.
        let keep = (1.0 - self.p.lr * self.p.weight_decay) as f32;
        let c = AdamStep {
            b1,
            b2,
            step_size,
            inv_sqrt_bc2,
            eps,
            keep,
        };
        for (k, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = stores.iter().find_map(|s| s.get(var.as_tensor())) else {
                continue;
            };
            let g = if g.is_contiguous() {
                g.clone()
            } else {
                g.contiguous()?
            };
            // In place on the variable's storage: no copies of the weights or the gradient.
            let op = AdamOp {
                moments: RefCell::new((&mut self.m[k], &mut self.v[k])),
                c,
            };
            var.as_tensor().inplace_op2(&g, &op)?;
        }
        Ok(())
    }
}

/// One Adam step of one variable, applied in place by candle with the gradient as source.
struct AdamOp<'a> {
    moments: RefCell<(&'a mut Vec<f32>, &'a mut Vec<f32>)>,
    c: AdamStep,
}

impl InplaceOp2 for AdamOp<'_> {
    fn name(&self) -> &'static str {
        "adam-step"
    }

    fn cpu_fwd(
        &self,
        w: &mut CpuStorage,
        wl: &Layout,
        g: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<()> {
        let (Some((w0, w1)), Some((g0, g1))) = (wl.contiguous_offsets(), gl.contiguous_offsets())
        else {
            candle_core::bail!("adam: variable and gradient must be contiguous");
        };
        let Ok(mut moments) = self.moments.try_borrow_mut() else {
            candle_core::bail!("adam: moments already borrowed");
        };
        let (m, v) = &mut *moments;
        let CpuStorage::F32(w) = w else {
            candle_core::bail!("adam: variables must be f32");
        };
        let w = &mut w[w0..w1];
        let g = &g.as_slice::<f32>()?[g0..g1];
        if g.len() != w.len() || m.len() != w.len() || v.len() != w.len() {
            candle_core::bail!("adam: gradient or moments do not match the variable");
        }
        kernels::adam(w, m, v, g, self.c);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Two steps on f(w) = sum(w^2 / 2) (gradient w) against the formula evaluated by hand.
    #[test]
    fn matches_the_adam_formula() {
        let w = Var::from_vec(vec![1.0f32, -2.0], 2, &Device::Cpu).unwrap();
        let p = AdamParams {
            lr: 0.1,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        };
        let mut opt = Adam::new(vec![("w".into(), w.clone())], p);
        let mut expect = [1.0f64, -2.0];
        let (mut m, mut v) = ([0.0f64; 2], [0.0f64; 2]);
        for t in 1..=2 {
            let loss = (w.as_tensor().sqr().unwrap().sum_all().unwrap() * 0.5).unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
            for i in 0..2 {
                let g = expect[i];
                m[i] = 0.9 * m[i] + 0.1 * g;
                v[i] = 0.999 * v[i] + 0.001 * g * g;
                let mh = m[i] / (1.0 - 0.9f64.powi(t));
                let vh = v[i] / (1.0 - 0.999f64.powi(t));
                expect[i] -= 0.1 * mh / (vh.sqrt() + 1e-8);
            }
        }
        let got = w.as_tensor().to_vec1::<f32>().unwrap();
        for i in 0..2 {
            assert!(
                (got[i] as f64 - expect[i]).abs() < 1e-5,
                "{got:?} vs {expect:?}"
            );
        }
        assert_eq!(opt.step, 2);
    }

    #[test]
    fn weight_decay_is_decoupled() {
        // With a zero gradient Adam's step is 0, so only the decay acts:
        // w <- (1 - lr * wd) w, here (1 - 0.1 * 0.5) = 0.95 per step.
        let w = Var::from_vec(vec![2.0f32, -4.0], 2, &Device::Cpu).unwrap();
        let p = AdamParams {
            lr: 0.1,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.5,
        };
        let mut opt = Adam::new(vec![("w".into(), w.clone())], p);
        for _ in 0..2 {
            // (w - stop_grad(w))^2 has gradient exactly 0 but keeps w in the graph.
            let c = w.as_tensor().detach();
            let loss = w
                .as_tensor()
                .sub(&c)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
        }
        let got = w.as_tensor().to_vec1::<f32>().unwrap();
        assert!((got[0] - 2.0 * 0.9025).abs() < 1e-6, "{got:?}");
        assert!((got[1] + 4.0 * 0.9025).abs() < 1e-6, "{got:?}");
    }
}
