//! CQL on state (Kumar et al. 2020), the BPR paper's second D4RL backbone, as the authors' rlkit
//! code runs it (`CQL_BPR_pretrain/examples/cql_mujoco_new.py` and its `CQLTrainer`, with the
//! flags of their launch scripts `CQL_original/run_on_149.sh` / `run_on_beluga.sh`): SAC with a
//! tanh-Gaussian policy and twin Q-functions (3×256 ReLU each), automatic entropy tuning
//! (target entropy −|A|), and the CQL(H) regulariser on each Q:
//!
//!   w·τ·mean_b logsumexp_j( [Q(s, a_rand) − log(0.5^|A|), Q(s, a'_{s'}) − log π(a'|s'),
//!                            Q(s, a_s) − log π(a|s)]_j / τ ) − w·mean_b Q(s, a_data)
//!
//! over N = 10 uniform actions, N policy actions at s and N policy actions at s' (scored at s, as
//! that code does), τ = temp 1, and a **fixed** weight w = min_q_weight 5 (the launch scripts'
//! `--min_q_weight=5.0 --lagrange_thresh=-1.0`: no Lagrange multiplier, the CQL paper's MuJoCo
//! setting). The Lagrange version stays one key away (`lagrange: true`, the argparse default with
//! threshold 5): each term is α'·(term − threshold), α' = clamp(exp(log α'), 0, 1e6), and log α'
//! climbs (−term1 − term2)/2. The TD target is deterministic (no entropy backup:
//! `--deterministic_backup True`), y = r + γ·(1 − done)·min Q̄(s', a'), targets Polyak-averaged
//! (τ 0.005) every update. The policy's loss is mean(α·log π − min Q(s, π(s))) from the first
//! update: the authors' trainer computes a behaviour-cloning loss for its first
//! `policy_eval_start` updates and then overwrites it with that one before the step, so their
//! runs never clone (`policy_eval_start` > 0 here clones by likelihood, mean(α·log π −
//! log π(a_data|s)), for that many updates: Kumar et al.'s stated intent, off by default).
//! Learning rates: policy 1e-4, α 1e-4 (rlkit gives α the policy's rate), Q 3e-4, α' 3e-4.
//! The authors' rlkit copy also fixes the policy's form and the networks' start: log σ clamped
//! to [−5, 2] (`rlkit/torch/sac/policies.py` LOG_SIG_MIN/MAX), log π with `TanhNormal`'s
//! log(1 − tanh²u + 1e-6) ([`LogDet::Rlkit`]), rlkit's `Mlp` initialisation ([`NetInit::Rlkit`])
//! and target Qs built as networks of their own ([`TargetStart::Separate`]); each is a key
//! (`log_std_min`, `log_det`, `init`, `targets`) for the variants other code runs.
//!
//! One update in rlkit's order: α steps first (log π of the policy before the update) and its
//! new value enters the policy loss; then α' and the Qs step, on losses of the parameters before
//! the update (one backward: the regulariser reads α' detached and α' reads the regulariser
//! detached, so each gets its own loss's gradient); then the policy steps on min Q of the Qs
//! *just stepped* (rlkit recomputes `q_new_actions` after the Q step), read through an
//! untracked copy.

use super::{alpha_loss, scalar, GaussianPolicy, LogScalar, StateBatch};
use super::{LogDet, NetInit, TanhGaussianForm, TargetStart};
use crate::model::heads::{detached_copy, logsumexp, mse, repeat_rows, Critic};
use crate::model::heads::{normal_noise, uniform_noise};
use crate::model::heads::{rlkit_mlp, torch_mlp};
use crate::model::params::CheckpointParts;
use crate::model::params::Target;
use crate::optim::{adam, Trained};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// CQL's defaults: the authors' `cql_mujoco_new.py` as their launch scripts run it, on their rlkit
/// copy (each value's source: `configs/agent-state.json`'s `sources`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CqlSettings {
    pub hidden_dim: usize,
    pub hidden_layers: usize,
    pub policy_lr: f64,
    pub qf_lr: f64,
    pub gamma: f64,
    pub tau: f64,
    /// Sampled actions of each kind (uniform, policy at s, policy at s') per state.
    pub num_random: usize,
    pub min_q_weight: f64,
    /// The logsumexp's temperature.
    pub temp: f64,
    /// Lagrange version (α' tuned to keep the regulariser near `lagrange_thresh`).
    pub lagrange: bool,
    pub lagrange_thresh: f64,
    /// Updates of behaviour cloning by likelihood before the policy climbs Q (0, the authors'
    /// effective value: their trainer overwrites the cloning loss).
    pub policy_eval_start: u64,
    pub log_std_min: f64,
    pub log_std_max: f64,
    /// log π's tanh correction: rlkit's log(1 − tanh²u + 1e-6) or the exact form.
    pub log_det: LogDet,
    /// The policy's and the Qs' initialisation.
    pub init: NetInit,
    /// The target Qs: drawn on their own (the authors') or copied from the online Qs.
    pub targets: TargetStart,
}

impl Default for CqlSettings {
    fn default() -> Self {
        CqlSettings {
            hidden_dim: 256,
            hidden_layers: 3,
            policy_lr: 1e-4,
            qf_lr: 3e-4,
            gamma: 0.99,
            tau: 5e-3,
            num_random: 10,
            min_q_weight: 5.0,
            temp: 1.0,
            lagrange: false,
            lagrange_thresh: 5.0,
            policy_eval_start: 0,
            log_std_min: -5.0,
            log_std_max: 2.0,
            log_det: LogDet::Rlkit,
            init: NetInit::Rlkit,
            targets: TargetStart::Separate,
        }
    }
}

/// The draws of one update: the policy's noise at s (for the policy and α losses) and at s'
/// (the TD target), and the regulariser's N uniform actions and noises per state.
pub struct CqlNoise {
    pub pi: Tensor<2>,
    pub next: Tensor<2>,
    /// (B·N, A) each, row b·N + j the j-th sample of state b.
    pub random_actions: Tensor<2>,
    pub curr: Tensor<2>,
    pub next_curr: Tensor<2>,
}

impl CqlNoise {
    pub fn draw(rng: &mut impl Rng, b: usize, a: usize, n: usize, device: &Device) -> Self {
        CqlNoise {
            pi: normal_noise(rng, b, a, device),
            next: normal_noise(rng, b, a, device),
            random_actions: uniform_noise(rng, b * n, a, -1.0, 1.0, device),
            curr: normal_noise(rng, b * n, a, device),
            next_curr: normal_noise(rng, b * n, a, device),
        }
    }
}

/// The Q and α' losses of one update, from the parameters before it.
pub struct CqlLosses {
    /// TD + regulariser, per Q.
    pub qf1: Tensor<1>,
    pub qf2: Tensor<1>,
    /// The regularisers before α' (what α' is tuned on).
    pub cql1: Tensor<1>,
    pub cql2: Tensor<1>,
    pub alpha_prime: Option<Tensor<1>>,
    pub q1_mean: Tensor<1>,
}

/// The policy's loss: mean(α·log π(ã|s) − min Q(s, ã)) through an untracked copy of `critic`
/// (the Qs after their step, in the update), or with `bc` the likelihood of the data's actions
/// in place of Q. `alpha` is the temperature after its step (detached).
#[allow(clippy::too_many_arguments)]
pub fn cql_policy_loss(
    policy: &GaussianPolicy,
    critic: &Critic,
    b: &StateBatch,
    alpha: Tensor<2>,
    log_pi: Tensor<2>,
    new_actions: Tensor<2>,
    bc: bool,
    s: &CqlSettings,
) -> Tensor<1> {
    if bc {
        (log_pi * alpha - policy.log_prob(b.state.clone(), b.action.clone(), s)).mean()
    } else {
        let frozen = detached_copy(critic);
        let (q1, q2) = frozen.forward(b.state.clone(), new_actions);
        (log_pi * alpha - q1.min_pair(q2)).mean()
    }
}

/// The Q losses (TD + regulariser) and α''s, from the same parameters.
pub fn cql_losses(
    policy: &GaussianPolicy,
    critic: &Critic,
    target: &Critic,
    alpha_prime: Option<&LogScalar>,
    b: &StateBatch,
    noise: &CqlNoise,
    s: &CqlSettings,
) -> CqlLosses {
    let [batch, a] = b.action.dims();
    let n = s.num_random;
    // The policy's distribution at s and s', once per state and without a graph (no loss here
    // trains the policy): the TD target's action and the regulariser's N samples per state
    // draw from it — repeating μ and σ, not the states, so the network reads B rows, not B·N.
    let untracked = detached_copy(policy);
    let (mean_s, log_std_s) = untracked.distribution(b.state.clone(), s);
    let (mean_next, log_std_next) = untracked.distribution(b.next_state.clone(), s);
    // The TD target (deterministic backup).
    let (next_actions, _) = GaussianPolicy::sample_from(
        mean_next.clone(),
        log_std_next.clone(),
        noise.next.clone(),
        s,
    );
    let (t1, t2) = target.forward(b.next_state.clone(), next_actions);
    let y = (b.reward.clone() + b.not_done.clone() * t1.min_pair(t2).mul_scalar(s.gamma)).detach();
    let (q1, q2) = critic.forward(b.state.clone(), b.action.clone());
    // The regulariser's samples, all scored at s: one critic pass over the 3·B·N rows (uniform,
    // policy at s, policy at s'), row b·N + j the j-th sample of state b.
    let state_rep = repeat_rows(b.state.clone(), n);
    let (curr, curr_log_pi) = GaussianPolicy::sample_from(
        repeat_rows(mean_s, n),
        repeat_rows(log_std_s, n),
        noise.curr.clone(),
        s,
    );
    let (next_curr, next_log_pi) = GaussianPolicy::sample_from(
        repeat_rows(mean_next, n),
        repeat_rows(log_std_next, n),
        noise.next_curr.clone(),
        s,
    );
    let rows = batch * n;
    let (q1_all, q2_all) = critic.forward(
        Tensor::cat(vec![state_rep.clone(), state_rep.clone(), state_rep], 0),
        Tensor::cat(vec![noise.random_actions.clone(), curr, next_curr], 0),
    );
    let random_density = (a as f64) * 0.5f64.ln();
    let regulariser = |all: Tensor<2>, q: &Tensor<2>| {
        let r = all.clone().narrow(0, 0, rows);
        let c = all.clone().narrow(0, rows, rows);
        let nx = all.narrow(0, 2 * rows, rows);
        let cat = Tensor::cat(
            vec![
                r.sub_scalar(random_density).reshape([batch, n]),
                (nx - next_log_pi.clone()).reshape([batch, n]),
                (c - curr_log_pi.clone()).reshape([batch, n]),
            ],
            1,
        );
        let lse = logsumexp(cat.div_scalar(s.temp));
        lse.mean().mul_scalar(s.min_q_weight * s.temp) - q.clone().mean().mul_scalar(s.min_q_weight)
    };
    let cql1 = regulariser(q1_all, &q1);
    let cql2 = regulariser(q2_all, &q2);
    let (reg1, reg2, alpha_prime_loss) = match alpha_prime {
        Some(ap) => {
            let ap_value = ap.value().clamp(0.0, 1e6).reshape([1]);
            let gap = |c: &Tensor<1>| c.clone().sub_scalar(s.lagrange_thresh);
            let reg1 = ap_value.clone().detach() * gap(&cql1);
            let reg2 = ap_value.clone().detach() * gap(&cql2);
            let loss = -(ap_value.clone() * gap(&cql1).detach() + ap_value * gap(&cql2).detach())
                .mul_scalar(0.5);
            (reg1, reg2, Some(loss))
        }
        None => (cql1.clone(), cql2.clone(), None),
    };
    CqlLosses {
        q1_mean: q1.clone().mean().detach(),
        qf1: mse(q1, y.clone()) + reg1,
        qf2: mse(q2, y) + reg2,
        cql1,
        cql2,
        alpha_prime: alpha_prime_loss,
    }
}

impl From<&CqlSettings> for TanhGaussianForm {
    fn from(s: &CqlSettings) -> Self {
        TanhGaussianForm {
            min: s.log_std_min,
            max: s.log_std_max,
            log_det: s.log_det,
        }
    }
}

/// Networks, targets, temperatures, optimizers and settings: one CQL agent.
pub struct Cql {
    pub policy: Trained<GaussianPolicy>,
    pub critic: Trained<Critic>,
    target: Target<Critic>,
    log_alpha: Trained<LogScalar>,
    log_alpha_prime: Trained<LogScalar>,
    pub settings: CqlSettings,
    pub updates: u64,
    action_dim: usize,
}

/// Per-update values for the metrics.
pub struct CqlStats {
    pub critic_loss: Tensor<1>,
    pub policy_loss: Tensor<1>,
    pub cql: Tensor<1>,
    pub alpha: Tensor<2>,
}

impl Cql {
    pub fn new(
        state_dim: usize,
        action_dim: usize,
        settings: CqlSettings,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let hidden = vec![settings.hidden_dim; settings.hidden_layers];
        let dims = |first: usize, last: usize| {
            let mut d = vec![first];
            d.extend(&hidden);
            d.push(last);
            d
        };
        // rlkit's `init_w`: 1e-3 for the policy's heads, 3e-3 for a Q's output layer.
        let mut net = |dims: &[usize], output_bound: f64| match settings.init {
            NetInit::Rlkit => rlkit_mlp(dims, output_bound, rng, device),
            NetInit::Torch => torch_mlp(dims, rng, device),
        };
        let policy = GaussianPolicy {
            net: net(&dims(state_dim, 2 * action_dim), 1e-3),
        };
        let q_dims = dims(state_dim + action_dim, 1);
        let mut twin = || Critic {
            trunk: None,
            q1: net(&q_dims, 3e-3),
            q2: net(&q_dims, 3e-3),
        };
        let critic = twin();
        let target = match settings.targets {
            TargetStart::Separate => Target::copy_of(&twin()),
            TargetStart::Copy => Target::copy_of(&critic),
        };
        let s = &settings;
        Cql {
            target,
            policy: Trained::new(policy, adam(1e-8), s.policy_lr),
            critic: Trained::new(critic, adam(1e-8), s.qf_lr),
            // rlkit's CQLTrainer: α at the policy's rate, α' at the Q's.
            log_alpha: Trained::new(LogScalar::new(1.0, device), adam(1e-8), s.policy_lr),
            log_alpha_prime: Trained::new(LogScalar::new(1.0, device), adam(1e-8), s.qf_lr),
            settings,
            updates: 0,
            action_dim,
        }
    }

    /// The target Qs.
    pub fn critic_target(&self) -> &Critic {
        &self.target
    }

    /// The checkpoint's contents, once for saving and loading.
    pub fn parts(&mut self, p: &mut impl CheckpointParts) -> anyhow::Result<()> {
        p.trained("policy", &mut self.policy)?;
        p.trained("critic", &mut self.critic)?;
        p.target("critic_target", &[], &mut self.target)?;
        p.trained("log_alpha", &mut self.log_alpha)?;
        p.trained("log_alpha_prime", &mut self.log_alpha_prime)
    }

    /// One update on `b` with the draws `noise`, in rlkit's order: α, then α' and the Qs, then
    /// the policy on the stepped Qs.
    pub fn update(&mut self, b: &StateBatch, noise: CqlNoise) -> CqlStats {
        let s = self.settings;
        let (new_actions, log_pi) = self.policy.sample(b.state.clone(), noise.pi.clone(), &s);
        let loss = alpha_loss(&self.log_alpha, log_pi.clone(), -(self.action_dim as f64));
        self.log_alpha.step(GradientsParams::from_grads(
            loss.backward(),
            &*self.log_alpha,
        ));
        let alpha = self.log_alpha.value().detach();

        let losses = cql_losses(
            &self.policy,
            &self.critic,
            &self.target,
            s.lagrange.then_some(&self.log_alpha_prime),
            b,
            &noise,
            &s,
        );
        let critic_loss = losses.qf1.clone() + losses.qf2.clone();
        let total = match &losses.alpha_prime {
            Some(ap) => critic_loss.clone() + ap.clone(),
            None => critic_loss.clone(),
        };
        let mut grads = total.backward();
        let g_critic = GradientsParams::from_module(&mut grads, &*self.critic);
        self.critic.step(g_critic);
        if s.lagrange {
            let g = GradientsParams::from_module(&mut grads, &*self.log_alpha_prime);
            self.log_alpha_prime.step(g);
        }

        let bc = self.updates < s.policy_eval_start;
        let policy_loss = cql_policy_loss(
            &self.policy,
            &self.critic,
            b,
            alpha.clone(),
            log_pi,
            new_actions,
            bc,
            &s,
        );
        let mut grads = policy_loss.backward();
        self.policy
            .step(GradientsParams::from_module(&mut grads, &*self.policy));
        self.target.polyak_from(&self.critic, s.tau);
        self.updates += 1;
        CqlStats {
            critic_loss: critic_loss.detach(),
            policy_loss: policy_loss.detach(),
            cql: ((losses.cql1 + losses.cql2).mul_scalar(0.5)).detach(),
            alpha,
        }
    }
}

impl super::StateLearner for Cql {
    fn step(
        &mut self,
        batch: &StateBatch,
        rng: &mut rand_chacha::ChaCha8Rng,
        device: &Device,
    ) -> super::StepValues {
        let [b, a] = batch.action.dims();
        let noise = CqlNoise::draw(rng, b, a, self.settings.num_random, device);
        let stats = self.update(batch, noise);
        super::StepValues {
            critic_loss: scalar(stats.critic_loss),
            actor_loss: Some(scalar(stats.policy_loss)),
            cql: Some(scalar(stats.cql)),
            ..Default::default()
        }
    }
    fn policy_layers(&self) -> Vec<crate::behaviour::mlp::DenseLayer> {
        super::dense_layers(&self.policy.net)
    }
    super::checkpoint_by_parts!();
}
