//! The BPR paper's D4RL half: `vbpr train --obs state --algo td3bc|cql|edac` on the state
//! (normalised for TD3+BC, raw for CQL and EDAC, as their authors' code), a frozen encoder's
//! features, or an encoder co-trained by BPR, evaluated in Gymnasium MuJoCo with D4RL normalised
//! scores. (State pretraining is `state_pretrain`, the settings `state_settings`, the run folder
//! both share `run_folder`.)
//!
//! The run is a workspace in drqv2's manner, over any backbone through [`StateLearner`]:
//! `StateWorkspace::new` sets it up (data, environment, inputs, the backbone, resume, config,
//! logs), `train` is the loop — a batch, `step`, the interval's sums, a metrics line and an
//! evaluation with its policy file and checkpoint when due — and `finish` writes the summary.
//! As the authors' `main.py` does: every `eval_every` updates, 10 episodes of the deterministic
//! policy, the same environment seeds at every evaluation; the frozen encoder's features of
//! every dataset state are computed once, before the first update (the authors recompute them
//! on every batch). Every draw comes from `(seed, stream, update)`, and a checkpoint is written
//! at each evaluation, so a resumed run equals an uninterrupted one.

pub use super::state_pretrain::{pretrain_state, StatePretrainLine, StatePretrainSummary};
pub use super::state_settings::{
    d4rl_task, EdacEnsemble, PerBackbone, StateAgentConfig, StateAlgo, StatePretrainConfig,
};

pub use super::run_folder::{default_out, StateRunArgs};

use super::run_folder::{load_dataset, open_folder, IntervalSums, RunFolder};
pub use super::state_inputs::StateEncoderChoice;
use super::state_inputs::{evaluation_env, Inputs};
use super::state_lines::chain_layers;
pub use super::state_lines::{StateAgentLine, StateEvalLine, StatePolicyFile, StateTrainSummary};
use crate::agent::state::cql::Cql;
use crate::agent::state::edac::Edac;
use crate::agent::state::td3bc::Td3bc;
use crate::agent::state::{StateBatch, StateLearner, StepValues};
use crate::behaviour::mlp::{dense_layer, MlpPolicyFile};
use crate::checkpoint;
use crate::data::state::{normalized_score, StateDataset};
use crate::data::tensors::matrix;
use crate::device::select_device;
use crate::metrics::JsonlWriter;
use crate::objective::bpr_state::{state_adam, BprState, BprStateNets};
use crate::objective::state_source::{batch_rows, gather};
use crate::objective::StateShape;
use crate::rng::{rng_for, stream};
use crate::schedule::due;
use anyhow::{bail, Context, Result};
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use std::path::Path;
use std::time::Instant;

/// A fresh backbone `algo` on `input_dim`-wide inputs, from the run's seed.
pub fn state_learner(
    algo: StateAlgo,
    input_dim: usize,
    action_dim: usize,
    cfg: &StateAgentConfig,
    device: &Device,
) -> Box<dyn StateLearner> {
    let mut rng = rng_for(cfg.seed, stream::INIT, 0);
    let (d, a) = (input_dim, action_dim);
    match algo {
        StateAlgo::Td3bc => Box::new(Td3bc::new(d, a, cfg.td3bc, &mut rng, device)),
        StateAlgo::Cql => Box::new(Cql::new(d, a, cfg.cql, &mut rng, device)),
        StateAlgo::Edac => Box::new(Edac::new(d, a, cfg.edac, &mut rng, device)),
    }
}

/// A fresh encoder trained by BPR in each update, and its optimizer.
type Cotrain = (BprState, ModuleOptimizer);

/// One state training run.
struct StateWorkspace<'a> {
    args: &'a StateRunArgs,
    algo: StateAlgo,
    cfg: &'a StateAgentConfig,
    ds: StateDataset,
    env: &'static str,
    reference: (f64, f64),
    device: Device,
    device_name: String,
    inputs: Inputs,
    not_done: Vec<f32>,
    agent: Box<dyn StateLearner>,
    cotrain: Option<Cotrain>,
    folder: RunFolder,
    eval_log: JsonlWriter,
    metrics: JsonlWriter,
    start: u64,
    t0: Instant,
    last_eval: Option<StateEvalLine>,
}

/// Train a state backbone on a state dataset, raw or on a frozen state encoder.
pub fn train_state(
    args: &StateRunArgs,
    algo: StateAlgo,
    cfg: &StateAgentConfig,
    encoder: &StateEncoderChoice,
) -> Result<StateTrainSummary> {
    let mut ws = StateWorkspace::new(args, algo, cfg, encoder)?;
    ws.train()?;
    ws.finish()
}

impl<'a> StateWorkspace<'a> {
    fn new(
        args: &'a StateRunArgs,
        algo: StateAlgo,
        cfg: &'a StateAgentConfig,
        encoder: &StateEncoderChoice,
    ) -> Result<Self> {
        if cfg.batch_size == 0 || cfg.log_every == 0 || cfg.eval_every == 0 {
            bail!("state training needs batch_size, log_every and eval_every >= 1");
        }
        let folder = open_folder(args, "eval.jsonl", cfg.steps)?;
        let ds = load_dataset(args)?;
        let (env, reference) = evaluation_env(&ds, args)?;
        let compute = select_device(args.device)?;
        let device: Device = compute.device.clone().autodiff();
        device.seed(cfg.seed);
        // Co-training: BPR's networks and settings as `vbpr pretrain --obs state` makes them,
        // from their own generator (the agent's initialisation is the same as without).
        let cotrain_cfg = StatePretrainConfig::load(None)?;
        let inputs = Inputs::new(&ds, args, algo, cfg, encoder, &cotrain_cfg, &device)?;
        let mut cotrain = (*encoder == StateEncoderChoice::Cotrain).then(|| {
            let shape = StateShape {
                obs_dim: ds.obs_dim,
                action_dim: ds.action_dim,
                hidden: cotrain_cfg.hidden_dim,
                feature_dim: cotrain_cfg.feature_dim,
                arch: cotrain_cfg.architecture,
            };
            let nets = BprStateNets::new(shape, &mut rng_for(cfg.seed, stream::INIT, 1), &device);
            (BprState::new(nets, cotrain_cfg.lr), state_adam())
        });
        let mut agent = state_learner(algo, inputs.input_dim, ds.action_dim, cfg, &device);
        if let Some(dir) = &folder.resume_from {
            agent.load(dir, folder.state.update)?;
            if let Some((bpr, optim)) = &mut cotrain {
                checkpoint::load_moving(&mut bpr.nets, dir, "bpr_state")?;
                let held = std::mem::replace(optim, state_adam());
                *optim = checkpoint::load_optim(held, dir, "bpr_state")?;
            }
        }
        // Only the chosen backbone's settings: the others' do not make this run another.
        let mut agent_cfg = serde_json::to_value(cfg)?;
        let sections = agent_cfg.as_object_mut().expect("a config is an object");
        for other in StateAlgo::ALL.iter().filter(|o| **o != algo) {
            sections.remove(other.name());
        }
        let cotrain_record = cotrain
            .as_ref()
            .map(|_| serde_json::json!({"objective": "bpr", "pretrain": &cotrain_cfg}));
        folder.config(
            &serde_json::json!({ "obs": "state", "algo": algo.name(), "dataset": args.dataset,
                "dataset_path": ds.path, "env": env, "encoder": encoder.to_string(),
                "encoder_card": inputs.encoder_card, "agent": agent_cfg,
                "device": compute.description, "cotrain": cotrain_record,
                "vbpr_version": crate::version() }),
            args.force,
        )?;
        // Lines past the checkpoint go (a resume redoes them); a run resumed with no
        // checkpoint at all (stopped inside its first evaluation) starts its logs afresh.
        let keep = Some(("step", folder.state.update));
        Ok(StateWorkspace {
            eval_log: JsonlWriter::open(&args.out.join("eval.jsonl"), keep)?,
            metrics: JsonlWriter::open(&args.out.join("metrics.jsonl"), keep)?,
            start: folder.state.update,
            t0: Instant::now(),
            not_done: ds.dones.iter().map(|x| 1.0 - x).collect(),
            args,
            algo,
            cfg,
            ds,
            env,
            reference,
            device,
            device_name: compute.description,
            inputs,
            agent,
            cotrain,
            folder,
            last_eval: None,
        })
    }

    /// The update loop: a batch, the co-trained encoder's step, the backbone's, the interval's
    /// sums; a metrics line, an evaluation and a checkpoint when due.
    fn train(&mut self) -> Result<()> {
        let cfg = self.cfg;
        while self.folder.state.update < cfg.steps {
            let u = self.folder.state.update;
            let mut rng = rng_for(cfg.seed, stream::TRAIN_STEP, u);
            let batch = self.batch(&batch_rows(self.ds.len(), cfg.batch_size, &mut rng));
            let values = self.agent.step(&batch, &mut rng, &self.device);
            if !values.critic_loss.is_finite() {
                bail!(
                    "{} on state: the critic loss is not finite at update {u}",
                    self.algo.name()
                );
            }
            add(&mut self.folder.state.interval, &values);
            self.folder.state.update += 1;
            let step = self.folder.state.update;
            let eval_due = due(step, cfg.eval_every, cfg.steps);
            // A log line at every evaluation too: checkpoints are taken there, so no log
            // interval straddles one and a resumed run's lines equal an uninterrupted run's.
            if due(step, cfg.log_every, cfg.steps) || eval_due {
                self.log(step)?;
            }
            if eval_due {
                self.evaluate(step)?;
                self.snapshot()?;
            }
            if let Some(bar) = &self.folder.bar {
                bar.set_position(step);
            }
            let (agent, cotrain) = (&mut self.agent, &self.cotrain);
            self.folder
                .boundary(|tmp| save(agent.as_mut(), cotrain.as_ref(), tmp))?;
        }
        Ok(())
    }

    /// The batch of `rows`; with co-training, the encoder's BPR step on it first and the
    /// batch's states then its features, detached.
    fn batch(&mut self, rows: &[usize]) -> StateBatch {
        let (b, a, id) = (rows.len(), self.ds.action_dim, self.inputs.batch_dim);
        let d = &self.device;
        let column = |v: &[f32]| -> Vec<f32> { rows.iter().map(|&r| v[r]).collect() };
        let mut batch = StateBatch {
            state: matrix(&gather(&self.inputs.states, id, rows), b, id, d),
            action: matrix(&gather(&self.ds.actions, a, rows), b, a, d),
            reward: matrix(&column(&self.ds.rewards), b, 1, d),
            next_state: matrix(&gather(&self.inputs.next_states, id, rows), b, id, d),
            not_done: matrix(&column(&self.not_done), b, 1, d),
        };
        if let Some((bpr, optim)) = &mut self.cotrain {
            let bpr_loss = bpr.step(batch.state.clone(), batch.action.clone(), optim);
            self.folder.state.interval.bpr += bpr_loss.into_scalar::<f32>() as f64;
            let encoder = crate::model::params::detached_copy(&bpr.nets.encoder);
            batch.state = encoder.forward(batch.state).detach();
            batch.next_state = encoder.forward(batch.next_state).detach();
        }
        batch
    }

    /// The metrics line of the interval that ends at `step`.
    fn log(&mut self, step: u64) -> Result<()> {
        let wall_s = self.folder.wall_s();
        let i = &self.folder.state.interval;
        let (n, actor_n) = (i.updates as f64, i.actor_updates as f64);
        let algo = self.algo;
        let td3bc_actor = algo == StateAlgo::Td3bc && i.actor_updates > 0;
        self.metrics.write(&StateAgentLine {
            step,
            critic_loss: i.critic / n,
            actor_loss: (i.actor_updates > 0).then(|| i.actor / actor_n),
            cql: (algo == StateAlgo::Cql).then(|| i.cql / n),
            q_diversity: (algo == StateAlgo::Edac && self.cfg.edac.eta > 0.0)
                .then(|| i.diversity / n),
            bpr_loss: self.cotrain.is_some().then(|| i.bpr / n),
            q_mean: td3bc_actor.then(|| i.q_mean / actor_n),
            q_max: td3bc_actor.then_some(i.q_max),
            bc: td3bc_actor.then(|| i.bc / actor_n),
            wall_s,
        })?;
        self.folder.state.interval = IntervalSums::default();
        Ok(())
    }

    /// `eval_episodes` episodes of the deterministic policy at `step`: the eval line, then the
    /// policy file.
    fn evaluate(&mut self, step: u64) -> Result<()> {
        let (encoder, arch) = match &self.cotrain {
            Some((bpr, _)) => {
                let e = &bpr.nets.encoder;
                (e.net.layers.iter().map(dense_layer).collect(), e.arch)
            }
            None => (self.inputs.encoder_layers.clone(), self.inputs.encoder_arch),
        };
        let policy = StatePolicyFile {
            state_mean: self.inputs.mean.clone(),
            state_std: self.inputs.std.clone(),
            mlp: MlpPolicyFile {
                task: self.env.to_string(),
                step,
                eval_return: f64::NAN,
                action_dim: self.ds.action_dim,
                state_dim: self.ds.obs_dim,
                layers: chain_layers(encoder, arch, self.agent.policy_layers()),
            },
        };
        let cfg = self.cfg;
        let seeds: Vec<u64> = (0..cfg.eval_episodes as u64)
            .map(|e| crate::rng::env_seed(crate::rng::EnvPurpose::Episode, cfg.seed, 0, e))
            .collect::<Result<_>>()?;
        // A stop asked for during the evaluation ends it between episodes: the run then
        // resumes from its last checkpoint (before this update), exactly.
        let episodes = crate::behaviour::evaluate_episodes(
            self.env,
            &seeds,
            self.args.workers,
            100_000,
            |s| policy.act(s),
        )
        .map_err(|e| match e.downcast::<crate::interrupt::Interrupted>() {
            Ok(stop) => crate::interrupt::Interrupted {
                out: self.args.out.clone(),
                at: format!(
                    "during the evaluation at update {step}; resuming continues from the last \
                     checkpoint ({})",
                    crate::checkpoint::latest(&self.args.out)
                        .map_or("none: from the start".to_string(), |c| c
                            .display()
                            .to_string())
                ),
                ..stop
            }
            .into(),
            Err(e) => e,
        })?;
        let (returns, lengths): (Vec<f64>, Vec<u64>) = episodes.into_iter().unzip();
        let scores: Vec<f64> = returns
            .iter()
            .map(|&r| normalized_score(r, self.reference))
            .collect();
        self.folder.state.wall_s = self.folder.wall_s();
        let line = StateEvalLine {
            step,
            env: self.env.to_string(),
            return_mean: returns.iter().sum::<f64>() / returns.len().max(1) as f64,
            normalized_score: scores.iter().sum::<f64>() / scores.len().max(1) as f64,
            returns,
            lengths,
            normalized_scores: scores,
            wall_s: self.folder.state.wall_s,
        };
        if let Some(bar) = &self.folder.bar {
            bar.set_message(format!("score {:.1}", line.normalized_score));
        }
        // The log first: a resume from an older checkpoint drops lines past it.
        self.eval_log.write(&line)?;
        let eval_return = line.return_mean;
        crate::config::write_json(
            &self.args.out.join("state_policy.json"),
            &StatePolicyFile {
                mlp: MlpPolicyFile {
                    eval_return,
                    ..policy.mlp
                },
                ..policy
            },
        )?;
        self.last_eval = Some(line);
        Ok(())
    }

    /// The checkpoint: the backbone's parts, a co-trained encoder's, the counters.
    fn snapshot(&mut self) -> Result<()> {
        let (agent, cotrain) = (&mut self.agent, &self.cotrain);
        self.folder
            .checkpoint(|tmp| save(agent.as_mut(), cotrain.as_ref(), tmp))
    }

    /// The summary (written last: a run with one is finished, what `vbpr sweep` skips).
    fn finish(mut self) -> Result<StateTrainSummary> {
        // A resumed run that had already reached its steps evaluated nothing now: its last
        // evaluation is the log's.
        if self.last_eval.is_none() {
            let path = self.args.out.join("eval.jsonl");
            let lines = crate::metrics::read_jsonl(&path)?;
            self.last_eval = lines
                .last()
                .cloned()
                .map(serde_json::from_value)
                .transpose()
                .with_context(|| format!("{}: unreadable last evaluation", path.display()))?;
        }
        let updates = self.folder.state.update;
        let seconds = self.t0.elapsed().as_secs_f64().max(1e-9);
        let summary = StateTrainSummary {
            updates,
            updates_per_s: (updates - self.start) as f64 / seconds,
            last_eval: self.last_eval,
            device: self.device_name,
            out_dir: self.args.out.clone(),
        };
        self.folder.finish(&summary)?;
        Ok(summary)
    }
}

/// One update's values into the interval's sums.
fn add(interval: &mut IntervalSums, values: &StepValues) {
    interval.critic += values.critic_loss;
    interval.updates += 1;
    if let Some(l) = values.actor_loss {
        interval.actor += l;
        interval.actor_updates += 1;
    }
    if let Some([q_mean, q_max, bc]) = values.actor_terms {
        interval.q_max = if interval.actor_updates == 1 {
            q_max
        } else {
            interval.q_max.max(q_max)
        };
        interval.q_mean += q_mean;
        interval.bc += bc;
    }
    interval.cql += values.cql.unwrap_or(0.0);
    interval.diversity += values.diversity.unwrap_or(0.0);
}

/// A state run's checkpoint files: the backbone's parts, and a co-trained encoder's.
fn save(agent: &mut dyn StateLearner, cotrain: Option<&Cotrain>, tmp: &Path) -> Result<()> {
    agent.save(tmp)?;
    if let Some((bpr, optim)) = cotrain {
        checkpoint::save_moving(&bpr.nets, tmp, "bpr_state")?;
        checkpoint::save_optim(optim, tmp, "bpr_state")?;
    }
    Ok(())
}
