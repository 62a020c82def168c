//! The training loop (Algorithm 1): per batch, stage 1 (input kernels and their barycenter,
//! on a helper thread while the encoders run) and stage 2 (the objective's loss, the embedding
//! kernels and couplings of the GW term, AdamW); per epoch, validation and a checkpoint.
//!
//! The parts live beside this file: [`data`] (the dataset and its checks), [`features`]
//! (stage-1 input features and the TCK fit), [`checkpoint`], [`log`] (JSONL, progress),
//! [`schedule`] (learning rate). Each trainer runs its rayon work on its own pool of
//! `optim.threads` threads, so trainers side by side in one process keep their counts.

pub mod checkpoint;
pub mod data;
pub mod features;
pub mod log;
pub mod schedule;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::module::Module;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use ndarray::{Array2, ArrayD};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use unioma_data::{ModalitySpec, Split};

pub use checkpoint::TrainState;
pub use data::{load_data, RunData};
pub use log::{EpochRecord, PhaseTimes};

use crate::config::{AlphaScale, LambdaOptimizer, TrainConfig};
use crate::error::{Result, TrainError};
use crate::loss::{BatchLoss, Forward, LossParts, LossSettings};
use crate::model::{BatchTensors, InputScaler, Model};
use crate::objectives::{l2_normalise, values, Objective, Registry};
use crate::structure::{stage1, InputFeatures, Stage1};

/// Outcome of [`train`].
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// The run folder.
    pub out: PathBuf,
    /// Method name.
    pub method: String,
    /// Modalities in run order.
    pub modalities: Vec<String>,
    /// Steps taken in all.
    pub steps: u64,
    /// Per-epoch records.
    pub epochs: Vec<EpochRecord>,
    /// Final lambda.
    pub lambda: Vec<f64>,
    /// Threads of the run's solver pool (input kernels, barycenters, couplings).
    pub threads: usize,
    /// The alpha the GW term was weighed with (see `objective.alpha_scale`).
    pub alpha: f64,
    /// Early stopping: the epoch whose weights the run kept.
    pub best_epoch: Option<usize>,
}

/// Mean validation losses of one pass over a split.
#[derive(Debug, Clone, Default)]
pub struct SplitLosses {
    /// Mean contrastive loss.
    pub contrastive: f64,
    /// Mean `GW(C*, K_z^m)` per modality (computed whatever the objective).
    pub gw: Vec<f64>,
}

/// A prepared run: data, features, model and optimiser, ready to step.
pub struct Trainer {
    /// Config.
    pub cfg: TrainConfig,
    /// Run folder.
    pub out: PathBuf,
    /// Data.
    pub data: RunData,
    features: Arc<BTreeMap<String, Vec<InputFeatures>>>,
    /// With `structure.prefetch`: the next step's stage 1, running.
    prefetch: Option<Prefetch>,
    /// Model.
    pub model: Model,
    optim: ModuleOptimizer,
    device: Device,
    objective: Box<dyn Objective>,
    gw: bool,
    /// Training state.
    pub state: TrainState,
    settings: LossSettings,
    scalers: Vec<InputScaler>,
    pool: Option<Arc<rayon::ThreadPool>>,
}

/// Stage 1 of the batch of step `step`, computed beside the step before it.
struct Prefetch {
    step: u64,
    handle: std::thread::JoinHandle<Result<crate::structure::Stage1>>,
}

fn optimizer(cfg: &TrainConfig) -> ModuleOptimizer {
    let mut c = AdamWConfig::new().with_weight_decay(cfg.optim.weight_decay as f32);
    if cfg.optim.clip_norm > 0.0 {
        c = c.with_grad_clipping(Some(GradientClippingConfig::Norm(
            cfg.optim.clip_norm as f32,
        )));
    }
    c.init()
}

/// [`stage1`] of `batch`: on `pool` when its modalities are solved in parallel, else on the
/// calling thread (its own, beside the step), holding none of the pool's threads.
fn placed_stage1(
    pool: Option<&rayon::ThreadPool>,
    features: &[InputFeatures],
    specs: &[ModalitySpec],
    opts: &crate::structure::StructureOptions,
    batch: &unioma_data::Batch,
    lambda: &[f64],
) -> Result<Stage1> {
    let run = || stage1(features, specs, opts, batch, lambda);
    if opts.parallel {
        install(pool, run)
    } else {
        run()
    }
}

/// Held while a model is seeded and initialised.
static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs `f` on `pool` (or on the caller's pool when there is none).
fn install<R: Send>(pool: Option<&rayon::ThreadPool>, f: impl FnOnce() -> R + Send) -> R {
    match pool {
        Some(p) => p.install(f),
        None => f(),
    }
}

/// Stage 1 of a step's batch: prefetched by the step before, or running beside this step's
/// encoders.
enum Pending<'s> {
    Ahead(std::thread::JoinHandle<Result<Stage1>>),
    Here(std::thread::ScopedJoinHandle<'s, Result<Stage1>>),
}

impl Pending<'_> {
    fn join(self) -> Result<Stage1> {
        match self {
            Pending::Ahead(h) => h.join(),
            Pending::Here(h) => h.join(),
        }
        .expect("stage 1 thread does not panic")
    }
}

impl Trainer {
    /// Checks the config against the data, builds features and the model; with `resume`, loads
    /// the run's checkpoint. Fails before any training on every config error.
    pub fn new(cfg: TrainConfig, out: &Path, resume: bool) -> Result<Self> {
        Self::with_registry(cfg, out, resume, &Registry::builtin())
    }

    /// [`Trainer::new`] with the objectives of `registry`.
    pub fn with_registry(
        cfg: TrainConfig,
        out: &Path,
        resume: bool,
        registry: &Registry,
    ) -> Result<Self> {
        cfg.check_with(registry)?;
        let data = load_data(&cfg)?;
        Self::from_data_with(cfg, data, out, resume, registry)
    }

    /// [`Trainer::new`] on data already in memory (`cfg.data.source` is then only a label).
    pub fn from_data(cfg: TrainConfig, data: RunData, out: &Path, resume: bool) -> Result<Self> {
        Self::from_data_with(cfg, data, out, resume, &Registry::builtin())
    }

    /// [`Trainer::from_data`] with the objectives of `registry`.
    pub fn from_data_with(
        cfg: TrainConfig,
        data: RunData,
        out: &Path,
        resume: bool,
        registry: &Registry,
    ) -> Result<Self> {
        cfg.check_with(registry)?;
        let method = registry.method(&cfg.objective.name)?;
        let mut objective = (method.entry.build)(cfg.objective.section(method.entry.name))?;
        let shape = data::check_against_data(&cfg, &data)?;
        objective.bind(&shape)?;
        let pool = match cfg.optim.threads {
            0 => None,
            n => Some(Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| TrainError::invalid("optim.threads", e.to_string()))?,
            )),
        };
        // Before anything is written: a device this binary or machine lacks is a config error.
        let target = crate::device::open(cfg.optim.device)?;
        std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, "creating", e))?;
        let checkpoint_path = out.join(checkpoint::FILE);
        let config_path = out.join("config.toml");
        // A run killed before its first checkpoint (during data loading or the TCK fit) has
        // its config.toml but no checkpoint: resuming it starts from step 0 (a fitted TCK
        // that was saved is reused).
        let started_fresh = resume && !checkpoint_path.exists();
        if started_fresh && !config_path.exists() {
            return Err(TrainError::NoCheckpoint {
                path: checkpoint_path,
            });
        }
        if resume {
            let text = unioma_io::read_bounded_to_string(&config_path)?;
            let saved = TrainConfig::from_toml_with_registry(
                &text,
                &config_path.display().to_string(),
                &[],
                registry,
            )?;
            if saved != cfg {
                return Err(TrainError::invalid(
                    "--resume",
                    "the config differs from the one the run was started with; resume with the same config and --set values",
                ));
            }
            if started_fresh {
                log::RunLog::remove(out)?;
            }
        } else {
            unioma_io::write_atomic(&config_path, cfg.to_toml().as_bytes())?;
            log::RunLog::remove(out)?;
        }
        let features = install(pool.as_deref(), || {
            features::input_features(&cfg, &data, out, resume)
        })?;
        // Initial weights are drawn on the CPU whatever the device, so that one seed gives
        // one model on every backend (each backend has its own random stream).
        let draw = crate::device::open(crate::config::ComputeDevice::Cpu)?;
        // The backend's seeded stream is one per process: trainers built side by side
        // (`experiment --jobs J`, parallel tests) would interleave their draws.
        let one = INIT.lock().unwrap_or_else(|e| e.into_inner());
        draw.seed(cfg.seed);
        let device = target.autodiff();
        let model = {
            let _one = one;
            let model = Model::new(
                &data.specs,
                &cfg.model,
                cfg.objective.temperature,
                objective.fuses(),
                &draw.autodiff(),
            )?;
            // burn initialises parameters lazily, on first use: draw them all now, in the
            // module's order, so that neither another trainer nor an evaluation before the
            // first step changes what they are.
            drop(model.clone().into_record());
            model
        };
        let model = if cfg.optim.device == crate::config::ComputeDevice::Cpu {
            model
        } else {
            // `fork`, not `to_device`: the parameters become leaves of the target's graph.
            model.fork(&device)
        };
        let optim = optimizer(&cfg);
        let tck_sums = if cfg.structure.series_kernel == crate::config::SeriesKernel::Tck {
            features::tck_checksums(out, &data)?
        } else {
            Default::default()
        };
        let (state, model, optim) = if resume && !started_fresh {
            let (state, model, optim) = checkpoint::load(&checkpoint_path, model, optim)?;
            if let Some((name, sum)) = state
                .inputs
                .iter()
                .find(|(name, sum)| tck_sums.get(*name) != Some(*sum))
            {
                return Err(TrainError::Corrupt {
                    path: out.join(name),
                    what: format!(
                        "the fitted TCK changed since the checkpoint (recorded CRC-32 {sum}, now {}); start the run again",
                        tck_sums.get(name).map_or("missing", String::as_str)
                    ),
                });
            }
            (state, model, optim)
        } else {
            let mut fresh = TrainState::fresh(cfg.seed);
            fresh.inputs = tck_sums;
            (fresh, model, optim)
        };
        let scalers = data
            .specs
            .iter()
            .map(|s| InputScaler::fit(s, &data.splits["train"].modalities[&s.name]))
            .collect();
        let mut settings = LossSettings::of(&cfg);
        // Stage 1 runs beside the step. On two threads one of them is the step's: stage 1 spread
        // over the pool left three busy threads on two cores (six-view, M = 5 / 6: UniOMA /
        // Pairwise medians 1.16 / 1.28x over six runs, against 1.13 / 1.15x over three serial
        // on its own thread; BENCHMARKS.md, issue 15 fourth round). Same results either way.
        settings.structure.parallel = install(pool.as_deref(), rayon::current_num_threads) > 2;
        let t = Trainer {
            settings,
            cfg,
            out: out.to_path_buf(),
            data,
            features: Arc::new(features),
            prefetch: None,
            model,
            optim,
            device,
            objective,
            gw: method.gw,
            state,
            scalers,
            pool,
        };
        if resume {
            t.check_state()?;
        }
        Ok(t)
    }

    /// Checks the loaded state against the config and the data (see
    /// [`checkpoint::check_state`]).
    fn check_state(&self) -> Result<()> {
        checkpoint::check_state(
            &self.out.join(checkpoint::FILE),
            &self.state,
            self.cfg.seed,
            self.cfg.optim.epochs,
            self.steps_per_epoch()?,
            self.cfg.optim.batch_size,
        )
    }

    /// Loads the bytes of a checkpoint file into copies of this trainer's model and optimiser
    /// and checks them like a resume would; returns the state. For integrity tests.
    pub fn check_checkpoint_bytes(&self, bytes: &[u8]) -> Result<TrainState> {
        let path = self.out.join(checkpoint::FILE);
        let (state, _, _) =
            checkpoint::load_bytes(&path, bytes, self.model.clone(), self.optim.clone())?;
        checkpoint::check_state(
            &path,
            &state,
            self.cfg.seed,
            self.cfg.optim.epochs,
            self.steps_per_epoch()?,
            self.cfg.optim.batch_size,
        )?;
        Ok(state)
    }

    /// Opens a run folder (its `config.toml` and `checkpoint.bin`) for evaluation or to go on.
    pub fn open(dir: &Path) -> Result<Trainer> {
        let checkpoint = dir.join(checkpoint::FILE);
        if !checkpoint.exists() {
            return Err(TrainError::NoCheckpoint { path: checkpoint });
        }
        let path = dir.join("config.toml");
        let text = unioma_io::read_bounded_to_string(&path)?;
        let cfg = TrainConfig::from_toml_with_overrides(&text, &path.display().to_string(), &[])?;
        Trainer::new(cfg, dir, true)
    }

    /// Threads of this trainer's solver pool.
    pub fn threads(&self) -> usize {
        install(self.pool.as_deref(), rayon::current_num_threads)
    }

    /// The batches of `split` in epoch `epoch`'s seeded order.
    pub fn batches(&self, split: &str, epoch: usize) -> Result<Vec<unioma_data::Batch>> {
        let mut b = unioma_data::batches(
            &self.data.splits[split],
            self.cfg.optim.batch_size,
            self.cfg.seed.wrapping_add(epoch as u64),
            self.cfg.data.downsample.as_deref(),
        )?;
        // A short last batch changes N (and the step time); drop it unless it is the only one.
        if b.len() > 1
            && b.last()
                .is_some_and(|l| l.indices.len() < self.cfg.optim.batch_size)
        {
            b.pop();
        }
        Ok(b)
    }

    fn steps_per_epoch(&self) -> Result<usize> {
        Ok(self.batches("train", 0)?.len())
    }

    /// Each modality's standardised inputs of `batch` on `device`.
    fn inputs(&self, batch: &unioma_data::Batch, device: &Device) -> Vec<burn::tensor::Tensor<2>> {
        self.data
            .specs
            .iter()
            .zip(&self.scalers)
            .map(|(s, sc)| sc.tensor(&batch.modalities[&s.name], device))
            .collect()
    }

    /// The batch on `device`: standardised inputs and, for a fusing objective, two augmented
    /// views drawn from `rng`.
    fn tensors(
        &self,
        batch: &unioma_data::Batch,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> BatchTensors {
        let specs = &self.data.specs;
        let x = self.inputs(batch, device);
        let rows: Vec<Vec<usize>> = specs.iter().map(|s| batch.rows[&s.name].clone()).collect();
        let views = self.objective.fuses().then(|| {
            let make = |rng: &mut ChaCha8Rng| -> Vec<burn::tensor::Tensor<2>> {
                specs
                    .iter()
                    .zip(&self.scalers)
                    .map(|(s, sc)| {
                        let mut a: ArrayD<f32> = batch.modalities[&s.name].clone();
                        let n = a.shape()[0];
                        let per = a.len() / n.max(1);
                        let flat = a.as_slice_mut().expect("batches are contiguous");
                        for i in 0..n {
                            crate::augment::augment(
                                s.kind,
                                &s.shape,
                                &mut flat[i * per..(i + 1) * per],
                                rng,
                            );
                        }
                        sc.tensor(&a, device)
                    })
                    .collect()
            };
            [make(rng), make(rng)]
        });
        BatchTensors { x, rows, views }
    }

    /// One optimiser step on `batch` at learning rate `lr`: the loss, its parts and the phase
    /// times. Stage 1 and the coupling solves run on this trainer's pool; burn's kernels run
    /// from the calling thread (on rayon's global pool), where their parallel sums have always
    /// run in one order: called from a pool worker, their split depends on work stealing and
    /// CoMM's weights then differ from run to run in the last bits.
    ///
    /// `next` is the batch of the following step: with `structure.prefetch` its stage 1 runs
    /// beside this step, at this step's lambda. Advances the step counter (which seeds the
    /// step's augmentations and matches a prefetched stage 1 to its step).
    pub fn step(
        &mut self,
        batch: &unioma_data::Batch,
        next: Option<&unioma_data::Batch>,
        lr: f64,
    ) -> Result<(f64, LossParts, PhaseTimes)> {
        let mut times = PhaseTimes::default();
        let t_start = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.cfg.seed ^ self.state.step.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let device = self.device.clone();
        let bt = self.tensors(batch, &mut rng, &device);
        times.data = t_start.elapsed().as_secs_f64();
        let lambda = self.model.lambda_values(self.cfg.objective.learn_lambda);
        let prefetching = self.gw && self.cfg.structure.prefetch;
        // This batch's stage 1: prefetched by the step before, else computed beside the
        // forward pass, at the lambda the prefetch would have used (after a resume: the
        // saved one).
        let ready = self
            .prefetch
            .take()
            .filter(|p| prefetching && p.step == self.state.step)
            .map(|p| p.handle);
        let here_lambda = match (&self.state.stage1_lambda, prefetching) {
            (Some(l), true) => l.clone(),
            _ => lambda.clone(),
        };
        let t_fwd = Instant::now();
        let features = &self.features["train"];
        let (specs, settings) = (&self.data.specs, &self.settings);
        let loss_fn = BatchLoss {
            model: &self.model,
            objective: self.objective.as_ref(),
            specs,
            settings,
            pool: self.pool.as_deref(),
        };
        let gw = self.gw;
        let forward = std::thread::scope(|scope| {
            // Stage 1 runs on its own thread while the encoders run; the join waits outside
            // the pool, so stage 1 can use the pool's threads (all of them, with one).
            let pending = gw.then(|| match ready {
                Some(h) => Pending::Ahead(h),
                None => Pending::Here(scope.spawn(|| {
                    let opts = &settings.structure;
                    placed_stage1(loss_fn.pool, features, specs, opts, batch, &here_lambda)
                })),
            });
            loss_fn.forward(&bt, &mut rng, pending.map(|p| move || p.join()))
        });
        // The next batch's stage 1 starts after this forward pass (whose GW work has the pool
        // first) and runs beside the backward pass and the optimiser.
        let upcoming = next.filter(|_| prefetching).map(|next| {
            let (features, specs) = (Arc::clone(&self.features), self.data.specs.clone());
            let (opts, pool) = (self.settings.structure, self.pool.clone());
            let (next, lambda) = (next.clone(), lambda.clone());
            std::thread::spawn(move || {
                placed_stage1(
                    pool.as_deref(),
                    &features["train"],
                    &specs,
                    &opts,
                    &next,
                    &lambda,
                )
            })
        });
        if prefetching {
            self.state.stage1_lambda = upcoming.is_some().then(|| lambda.clone());
            self.prefetch = upcoming.map(|handle| Prefetch {
                step: self.state.step + 1,
                handle,
            });
        }
        let Forward {
            parts,
            stage1,
            times: ft,
        } = forward?;
        if let Some(s) = &stage1 {
            times.kernels = s.kernel_seconds;
            times.barycenter = s.barycenter_seconds;
        }
        times.stage1_wait = ft.stage1_wait;
        times.couplings = ft.couplings;
        times.couplings_wait = ft.couplings_wait;
        times.transfer = ft.transfer;
        // The stage-1 wait is the GW worker's, beside the encoders: not on this thread.
        times.forward = t_fwd.elapsed().as_secs_f64() - times.couplings_wait - times.transfer;

        let alpha = self.alpha_for(&parts)?;
        let total = parts.total(alpha);
        let loss = values(total.clone().detach())[0];
        if !loss.is_finite() {
            return Err(TrainError::NonFinite {
                step: self.state.step,
                what: "loss".into(),
                value: loss,
            });
        }
        let t_bwd = Instant::now();
        let mut grads = GradientsParams::from_grads(total.backward(), &self.model);
        times.backward = t_bwd.elapsed().as_secs_f64();
        let t_opt = Instant::now();
        let o = &self.cfg.objective;
        // Plain gradient steps on w, apart from AdamW (Algorithm 1), per unit alpha.
        let lambda_grad = (o.lambda_optimizer == LambdaOptimizer::Sgd && alpha > 0.0)
            .then(|| grads.remove::<1>(self.model.lambda_logits.id))
            .flatten();
        self.model = self.optim.step(lr, self.model.clone(), grads);
        if let Some(g) = lambda_grad {
            let id = self.model.lambda_logits.id;
            let w = self.model.lambda_logits.val().inner() - g.mul_scalar(o.lambda_lr / alpha);
            self.model.lambda_logits = burn::module::Param::initialized(
                id,
                burn::tensor::Tensor::from_inner(w).require_grad(),
            );
        }
        times.optimiser = t_opt.elapsed().as_secs_f64();
        times.total = t_start.elapsed().as_secs_f64();
        self.state.step += 1;
        Ok((loss, parts, times))
    }

    /// Blocks until the prefetched stage 1 of the next step (if any) has finished, so that a
    /// benchmark interleaving several trainers keeps this one's background work out of
    /// another's timed steps.
    pub fn settle_prefetch(&self) {
        if let Some(p) = &self.prefetch {
            while !p.handle.is_finished() {
                std::thread::sleep(std::time::Duration::from_micros(20));
            }
        }
    }

    /// The alpha of this step: the configured one, or (`relative`) the one fixed on the first
    /// step so that the GW term was `alpha` times the contrastive loss there.
    fn alpha_for(&mut self, parts: &LossParts) -> Result<f64> {
        let o = &self.cfg.objective;
        if !self.gw || o.alpha_scale == AlphaScale::Absolute {
            return Ok(o.alpha);
        }
        if let Some(a) = self.state.alpha {
            return Ok(a);
        }
        let g = parts.weighted_gw();
        if !(g.is_finite() && g > 0.0 && parts.contrastive.is_finite()) {
            return Err(TrainError::invalid(
                "objective.alpha_scale",
                format!(
                    "`relative` needs a positive GW term on the first step to scale by, got {g} (contrastive {})",
                    parts.contrastive
                ),
            ));
        }
        let a = o.alpha * parts.contrastive / g;
        self.state.alpha = Some(a);
        Ok(a)
    }

    /// The alpha the GW term is weighed with (before the first `relative` step: the
    /// configured value).
    pub fn alpha(&self) -> f64 {
        self.state.alpha.unwrap_or(self.cfg.objective.alpha)
    }

    fn save_checkpoint(&self) -> Result<()> {
        checkpoint::save(
            &self.out.join(checkpoint::FILE),
            &self.state,
            &self.model,
            &self.optim,
        )
    }

    /// Trains to the end of the schedule (or until `stop_after` steps in all, to simulate an
    /// interruption), checkpointing every `log.checkpoint_every` steps and at each epoch end.
    pub fn run(&mut self, stop_after: Option<u64>) -> Result<TrainSummary> {
        let per_epoch = self.steps_per_epoch()?;
        let total_steps = (per_epoch * self.cfg.optim.epochs) as u64;
        let mut log = log::RunLog::open(&self.out)?;
        let bar = log::progress(self.cfg.log.progress, total_steps, self.state.step);
        while !self.state.finished && self.state.epoch < self.cfg.optim.epochs {
            let epoch = self.state.epoch;
            let batches = self.batches("train", epoch)?;
            // After a resume this times only the epoch's remaining steps.
            let t_epoch = Instant::now();
            let mut seen_now = 0usize;
            for batch in batches.iter().skip(self.state.batch_in_epoch) {
                if stop_after.is_some_and(|s| self.state.step >= s) {
                    self.save_checkpoint()?;
                    bar.abandon();
                    return Ok(self.summary());
                }
                let lr = schedule::learning_rate(&self.cfg.optim, self.state.step, total_steps);
                let next = batches.get(self.state.batch_in_epoch + 1);
                let step = self.state.step;
                let (loss, parts, times) = self.step(batch, next, lr)?;
                self.state.epoch_loss_sum += loss;
                self.state.epoch_samples += batch.indices.len();
                seen_now += batch.indices.len();
                log.step(step, epoch + 1, lr, loss, &parts, &times)?;
                self.state.batch_in_epoch += 1;
                bar.set_message(log::progress_message(
                    loss,
                    &parts,
                    batch.indices.len(),
                    times.total,
                ));
                bar.inc(1);
                let every = self.cfg.log.checkpoint_every as u64;
                if every > 0 && self.state.step.is_multiple_of(every) {
                    self.save_checkpoint()?;
                }
            }
            let seconds = t_epoch.elapsed().as_secs_f64();
            let val = self.split_losses("val")?;
            let lambda = self.model.lambda_values(self.cfg.objective.learn_lambda);
            let val_loss = val.contrastive
                + if self.gw {
                    self.alpha() * val.gw.iter().zip(&lambda).map(|(d, l)| d * l).sum::<f64>()
                } else {
                    0.0
                };
            let record = EpochRecord {
                epoch: epoch + 1,
                train_loss: self.state.epoch_loss_sum / per_epoch.max(1) as f64,
                val_contrastive: val.contrastive,
                val_gw: val.gw,
                val_loss,
                lambda,
                seconds,
                samples_per_second: seen_now as f64 / seconds.max(1e-9),
            };
            log.epoch(&record)?;
            self.state.epochs.push(record);
            self.state.epoch += 1;
            self.state.batch_in_epoch = 0;
            self.state.epoch_loss_sum = 0.0;
            self.state.epoch_samples = 0;
            if self.cfg.optim.patience > 0 {
                self.early_stopping(val_loss)?;
            }
            if self.state.epoch == self.cfg.optim.epochs {
                self.state.finished = true;
                if self.state.best.is_some() {
                    self.keep_best()?;
                }
            }
            self.save_checkpoint()?;
        }
        bar.finish_and_clear();
        let summary = self.summary();
        let path = self.out.join("summary.json");
        unioma_io::write_atomic(
            &path,
            serde_json::to_string_pretty(&summary)
                .expect("summary serialises")
                .as_bytes(),
        )?;
        Ok(summary)
    }

    /// Records the epoch's validation loss; past `optim.patience` epochs without improvement,
    /// ends the run with the best epoch's weights.
    fn early_stopping(&mut self, val_loss: f64) -> Result<()> {
        let epoch = self.state.epoch;
        let better = self
            .state
            .best
            .is_none_or(|(_, b)| val_loss < b - self.cfg.optim.min_delta);
        if better {
            self.state.best = Some((epoch, val_loss));
            self.state.stale_epochs = 0;
            checkpoint::save(
                &self.out.join(checkpoint::BEST_FILE),
                &self.state,
                &self.model,
                &self.optim,
            )?;
        } else {
            self.state.stale_epochs += 1;
            if self.state.stale_epochs >= self.cfg.optim.patience {
                self.state.finished = true;
                self.keep_best()?;
            }
        }
        Ok(())
    }

    /// Puts the best epoch's weights (and optimiser state) back in place of the last ones.
    fn keep_best(&mut self) -> Result<()> {
        let (_, model, optim) = checkpoint::load(
            &self.out.join(checkpoint::BEST_FILE),
            self.model.clone(),
            optimizer(&self.cfg),
        )?;
        self.model = model;
        self.optim = optim;
        Ok(())
    }

    fn summary(&self) -> TrainSummary {
        TrainSummary {
            out: self.out.clone(),
            method: self.cfg.objective.name.clone(),
            modalities: self.data.modality_names(),
            steps: self.state.step,
            epochs: self.state.epochs.clone(),
            lambda: self.model.lambda_values(self.cfg.objective.learn_lambda),
            threads: self.threads(),
            alpha: self.alpha(),
            best_epoch: self.state.best.map(|(e, _)| e),
        }
    }

    /// Mean contrastive loss and `GW(C*, K_z^m)` over the batches of `split`, without
    /// gradients; `C*` uses the current lambda.
    pub fn split_losses(&self, split: &str) -> Result<SplitLosses> {
        let pool = self.pool.as_deref();
        let device = self.device.clone().inner();
        let model = self.model.valid();
        let batches = self.batches(split, 0)?;
        let lambda = model.lambda_values(self.cfg.objective.learn_lambda);
        let m = self.data.specs.len();
        let mut out = SplitLosses {
            contrastive: 0.0,
            gw: vec![0.0; m],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed ^ 0x5EED_0F0A_11DA_7A00);
        for batch in &batches {
            let bt = self.tensors(batch, &mut rng, &device);
            let loss_fn = BatchLoss {
                model: &model,
                objective: self.objective.as_ref(),
                specs: &self.data.specs,
                settings: &self.settings,
                pool,
            };
            // The GW term is measured whatever the objective.
            let s1 = || {
                let (features, specs) = (&self.features[split], &self.data.specs);
                placed_stage1(
                    pool,
                    features,
                    specs,
                    &self.settings.structure,
                    batch,
                    &lambda,
                )
            };
            let parts = loss_fn.forward(&bt, &mut rng, Some(s1))?.parts;
            out.contrastive += parts.contrastive;
            for (acc, g) in out.gw.iter_mut().zip(&parts.gw) {
                *acc += g;
            }
        }
        let b = batches.len().max(1) as f64;
        out.contrastive /= b;
        out.gw.iter_mut().for_each(|g| *g /= b);
        Ok(out)
    }

    /// Embeddings `(N, d)` of every modality over a split, in batches, without gradients.
    pub fn embed_split(&self, split: &str) -> Result<Vec<Array2<f64>>> {
        let data = self.data.splits.get(split).ok_or_else(|| {
            TrainError::invalid("split", format!("the dataset has no `{split}` split"))
        })?;
        embed_split(
            &self.model,
            &self.data.specs,
            &self.scalers,
            data,
            self.cfg.optim.batch_size,
            &self.device.clone().inner(),
        )
    }

    /// The input kernels `K_x^m` and the embedding kernels `K_z^m` of the frozen encoders on
    /// each batch of `split` (what the structure metrics of the evaluation compare).
    pub fn split_kernels(&self, split: &str) -> Result<Vec<BatchKernels>> {
        let device = self.device.clone().inner();
        let model = self.model.valid();
        let s = &self.settings.structure;
        let feats: Vec<&InputFeatures> = self.features[split].iter().collect();
        let mut out = Vec::new();
        for batch in &self.batches(split, 0)? {
            let rows = crate::structure::split_rows(&self.data.specs, batch);
            let input = install(self.pool.as_deref(), || {
                crate::structure::input_kernels(&feats, &rows, true)
            })?;
            let embedding = model
                .embed(&self.inputs(batch, &device), &self.data.specs)
                .into_iter()
                .map(|z| {
                    let zn = crate::structure::detach_one(&l2_normalise(z));
                    crate::structure::embedding_kernel(
                        zn.view(),
                        s.embedding_kernel,
                        s.embedding_gamma_max,
                    )
                })
                .collect();
            out.push(BatchKernels { input, embedding });
        }
        Ok(out)
    }
}

/// One batch's kernels per modality, in run order.
#[derive(Debug, Clone)]
pub struct BatchKernels {
    /// `K_x^m`.
    pub input: Vec<Array2<f64>>,
    /// `K_z^m` of the frozen encoders.
    pub embedding: Vec<Array2<f64>>,
}

/// Embeddings of every modality over `split` with a frozen model.
pub fn embed_split(
    model: &Model,
    specs: &[ModalitySpec],
    scalers: &[InputScaler],
    split: &Split,
    batch: usize,
    device: &Device,
) -> Result<Vec<Array2<f64>>> {
    let model = model.valid();
    let d = model.encoders.len();
    let mut out: Vec<Vec<f64>> = vec![Vec::new(); d];
    let mut width = vec![0usize; d];
    let mut start = 0;
    while start < split.n {
        let end = (start + batch).min(split.n);
        let idx: Vec<usize> = (start..end).collect();
        let x: Vec<_> = specs
            .iter()
            .zip(scalers)
            .map(|(s, sc)| {
                sc.tensor(
                    &split.modalities[&s.name].select(ndarray::Axis(0), &idx),
                    device,
                )
            })
            .collect();
        for (m, z) in model.embed(&x, specs).into_iter().enumerate() {
            width[m] = z.dims()[1];
            out[m].extend(values(z));
        }
        start = end;
    }
    Ok(out
        .into_iter()
        .zip(width)
        .map(|(v, w)| Array2::from_shape_vec((split.n, w), v).expect("rows of width w"))
        .collect())
}

/// Trains `cfg` into `out` (or resumes the run there) and returns its summary.
pub fn train(cfg: TrainConfig, out: &Path, resume: bool) -> Result<TrainSummary> {
    Trainer::new(cfg, out, resume)?.run(None)
}
