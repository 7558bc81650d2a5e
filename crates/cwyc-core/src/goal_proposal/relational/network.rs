//! The networks of Eq. S8, `G(s) = exp(−γ Σ_{k<l} ‖w¹_kl s_k + w²_kl s_l + w³_kl‖²)`: one
//! [`Net`] (weights `w¹, w², w³`, `β = ln γ`, its Adam and its buffers) per ordered pair of
//! distinct tasks, built by [`RelationalGoals::new`] over the configured coordinate pairs
//! ([`super::LearnedGoalConfig::pairs`]) and initialised as [`GoalInit`] says; the forward pass
//! with the exploration noise of [`GoalInit::ZeroNoise`].

use candle_core::{Device, Tensor, Var};

use super::{GoalInit, LearnedGoalConfig, PairCoordinates, RelationalGoals, RowBuffer, tensor_err};
use crate::error::{Error, Result};
use crate::nn;
use crate::optim::{Adam, AdamConfig};
use crate::rng::Rng;
use crate::task::GoalSpace;

pub(super) struct Net {
    pub(super) w1: Var,
    pub(super) w2: Var,
    pub(super) w3: Var,
    pub(super) beta: Var,
    pub(super) adam: Adam,
    pub(super) positives: RowBuffer,
    pub(super) negatives: RowBuffer,
    pub(super) needs_reset: bool,
    /// Host copies of `w¹, w², w³`, refreshed whenever the parameters change (creation,
    /// `update`, `restore_learned`), so that `propose` does not copy tensors every call.
    pub(super) host: [Vec<f32>; 3],
}

impl Net {
    pub(super) fn refresh_host(&mut self) -> candle_core::Result<()> {
        let read = |v: &Var| v.as_tensor().flatten_all()?.to_vec1::<f32>();
        self.host = [read(&self.w1)?, read(&self.w2)?, read(&self.w3)?];
        Ok(())
    }
}

impl RelationalGoals {
    /// One network per ordered pair of distinct tasks, initialised from `rng`
    /// ([`LearnedGoalConfig::init`]).
    ///
    /// # Errors
    /// [`Error::Config`] for invalid settings or a goal space outside the observation.
    pub fn new(
        config: &LearnedGoalConfig,
        obs_dim: usize,
        goal_spaces: Vec<GoalSpace>,
        rng: &mut Rng,
    ) -> Result<Self> {
        config.validate()?;
        crate::goal_proposal::check_spaces(obs_dim, &goal_spaces)?;
        let dev = Device::Cpu;
        let mut coords: Vec<usize> = match config.pairs {
            PairCoordinates::All => (0..obs_dim).collect(),
            PairCoordinates::GoalSpaces => goal_spaces
                .iter()
                .flat_map(|g| g.indices.iter().copied())
                .collect(),
        };
        coords.sort_unstable();
        coords.dedup();
        let pairs: Vec<(usize, usize)> = coords
            .iter()
            .enumerate()
            .flat_map(|(i, &k)| coords[i + 1..].iter().map(move |&l| (k, l)))
            .collect();
        let p = pairs.len();
        let (mut e1, mut e2) = (vec![0.0f32; obs_dim * p], vec![0.0f32; obs_dim * p]);
        for (i, &(k, l)) in pairs.iter().enumerate() {
            e1[k * p + i] = 1.0;
            e2[l * p + i] = 1.0;
        }
        let terr = |source| Error::Tensor {
            component: "goal_proposal".into(),
            source,
        };
        let e1 = nn::matrix(&e1, obs_dim, p, &dev).map_err(terr)?;
        let e2 = nn::matrix(&e2, obs_dim, p, &dev).map_err(terr)?;
        let k = goal_spaces.len();
        let mut me = Self {
            config: config.clone(),
            obs_dim,
            goal_spaces,
            pairs,
            e1,
            e2,
            nets: Vec::with_capacity(k * k),
            dev,
        };
        for c in 0..k {
            for n in 0..k {
                me.nets.push(if c == n {
                    None
                } else {
                    Some(me.fresh_net(c, n, rng)?)
                });
            }
        }
        Ok(me)
    }

    fn fresh_params(&self, rng: &mut Rng) -> [Vec<f32>; 3] {
        let p = self.pairs.len();
        let mut draw = || -> Vec<f32> {
            match self.config.init {
                GoalInit::Normal { std } => (0..p).map(|_| rng.normal() * std as f32).collect(),
                GoalInit::ZeroNoise { .. } => vec![0.0; p],
            }
        };
        [draw(), draw(), draw()]
    }

    pub(super) fn fresh_net(&self, c: usize, n: usize, rng: &mut Rng) -> Result<Net> {
        let p = self.pairs.len();
        let [w1, w2, w3] = self.fresh_params(rng);
        let host = [w1.clone(), w2.clone(), w3.clone()];
        let terr = tensor_err(c, n);
        let var = |v: Vec<f32>| Var::from_vec(v, (1, p), &self.dev).map_err(&terr);
        let (w1, w2, w3) = (var(w1)?, var(w2)?, var(w3)?);
        let beta =
            Var::from_vec(vec![self.config.gamma.ln() as f32], (1, 1), &self.dev).map_err(&terr)?;
        let mut vars = vec![w1.clone(), w2.clone(), w3.clone()];
        if self.config.train_gamma {
            vars.push(beta.clone());
        }
        let adam = Adam::new(
            vars,
            AdamConfig {
                lr: self.config.lr,
                ..AdamConfig::default()
            },
        );
        Ok(Net {
            w1,
            w2,
            w3,
            beta,
            adam,
            positives: RowBuffer::new(self.obs_dim, self.config.positive_capacity),
            negatives: RowBuffer::new(self.obs_dim, self.config.negative_capacity),
            needs_reset: false,
            host,
        })
    }

    pub(super) fn noise(&self, rng: &mut Rng) -> Option<(Vec<f32>, Vec<f32>)> {
        match self.config.init {
            GoalInit::ZeroNoise { sigma } => {
                let p = self.pairs.len();
                let mut a = vec![0.0f32; p];
                let mut b = vec![0.0f32; p];
                rng.fill_normal(&mut a);
                rng.fill_normal(&mut b);
                let s = sigma as f32;
                a.iter_mut().chain(b.iter_mut()).for_each(|x| *x *= s);
                Some((a, b))
            }
            GoalInit::Normal { .. } => None,
        }
    }

    /// `G(s)` for a batch `s: (N, n)`, with optional additive noise on `w¹, w²`.
    pub(super) fn forward(
        &self,
        net: &Net,
        s: &Tensor,
        noise: Option<&(Vec<f32>, Vec<f32>)>,
    ) -> candle_core::Result<Tensor> {
        let p = self.pairs.len();
        let (mut w1, mut w2) = (net.w1.as_tensor().clone(), net.w2.as_tensor().clone());
        if let Some((a, b)) = noise {
            w1 = w1.add(&Tensor::from_slice(a, (1, p), &self.dev)?)?;
            w2 = w2.add(&Tensor::from_slice(b, (1, p), &self.dev)?)?;
        }
        let h = s
            .matmul(&self.e1)?
            .broadcast_mul(&w1)?
            .add(&s.matmul(&self.e2)?.broadcast_mul(&w2)?)?
            .broadcast_add(net.w3.as_tensor())?;
        let c = if self.config.half { 0.5 } else { 1.0 };
        let gamma = net.beta.as_tensor().exp()?;
        let e = nn::row_sum(&h.sqr()?)?.broadcast_mul(&gamma)?;
        (e * (-c))?.exp()
    }

    pub(super) fn net(&self, c: usize, n: usize) -> Option<&Net> {
        self.nets
            .get(c * self.goal_spaces.len() + n)
            .and_then(Option::as_ref)
    }
}
