//! Building a trainer: the config checked against the data, the run folder prepared (a fresh
//! run's config written, a resumed run's compared), the input features fitted, the model drawn
//! and, when resuming, the checkpoint restored.

use std::path::Path;
use std::sync::Arc;

use burn::module::Module;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, ModuleOptimizer};
use burn::tensor::Device;

use super::{checkpoint, data, features, install, load_data, log, RunData, TrainState, Trainer};

use crate::config::{ComputeDevice, SeriesKernel, TrainConfig};
use crate::error::{Result, TrainError};
use crate::loss::LossSettings;
use crate::model::{InputScaler, Model};
use crate::objectives::Registry;

/// AdamW with the run's weight decay and gradient clip.
pub(super) fn optimizer(cfg: &TrainConfig) -> ModuleOptimizer {
    let mut c = AdamWConfig::new().with_weight_decay(cfg.optim.weight_decay as f32);
    if cfg.optim.clip_norm > 0.0 {
        c = c.with_grad_clipping(Some(GradientClippingConfig::Norm(
            cfg.optim.clip_norm as f32,
        )));
    }
    c.init()
}

/// Held while a model is seeded and initialised.
static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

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

    /// [`Trainer::new`] on data already in memory (`cfg.data` is then only a label).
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
        let pool = solver_pool(cfg.optim.threads)?;
        // Before anything is written: a device this binary or machine lacks is a config error.
        let target = crate::device::open(cfg.optim.device)?;
        // Before the first write: a second writer of this folder is refused here.
        let lock = unioma_io::FolderLock::acquire(out)?;
        let started_fresh = prepare_folder(&cfg, out, resume, registry)?;
        let features = install(pool.as_deref(), || {
            features::input_features(&cfg, &data, out, resume)
        })?;
        let model = draw_model(&cfg, &data, objective.fuses(), &target)?;
        let device = target.autodiff();
        let optim = optimizer(&cfg);
        let (state, model, optim) = if resume && !started_fresh {
            let restored = restore(&cfg, &data, out, model, optim)?;
            // Steps logged after the checkpoint are run again: their lines go.
            log::RunLog::truncate_to(out, restored.0.step, restored.0.epochs.len())?;
            restored
        } else {
            let mut fresh = TrainState::fresh(cfg.seed);
            fresh.inputs = recorded_inputs(&cfg, &data, out)?;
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
        // on its own thread; BENCHMARKS.md, "Training step"). Same results either way.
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
            lock,
        };
        if resume {
            t.check_state()?;
        }
        Ok(t)
    }

    /// Checks the loaded state against the config and the data (see
    /// [`checkpoint::check_state`]).
    pub(super) fn check_state(&self) -> Result<()> {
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
}

/// The run's own solver pool of `threads` threads (0: the caller's pool).
fn solver_pool(threads: usize) -> Result<Option<Arc<rayon::ThreadPool>>> {
    if threads == 0 {
        return Ok(None);
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map(|p| Some(Arc::new(p)))
        .map_err(|e| TrainError::invalid("optim.threads", e.to_string()))
}

/// Prepares the run folder: a fresh run writes its config (and clears an old log); a resumed
/// run's config must equal the saved one. Returns whether a resumed run has no checkpoint yet
/// (killed during data loading or the TCK fit: it starts from step 0, reusing a saved TCK).
fn prepare_folder(
    cfg: &TrainConfig,
    out: &Path,
    resume: bool,
    registry: &Registry,
) -> Result<bool> {
    let checkpoint_path = out.join(checkpoint::FILE);
    let config_path = out.join("config.toml");
    let started_fresh = resume && !checkpoint_path.exists();
    if started_fresh && !config_path.exists() {
        return Err(TrainError::NoCheckpoint {
            path: checkpoint_path,
        });
    }
    let saved = || -> Result<TrainConfig> {
        let text = unioma_io::read_bounded_to_string(&config_path)?;
        let name = config_path.display().to_string();
        TrainConfig::from_toml_with_registry(&text, &name, &[], registry)
    };
    if resume {
        if &saved()? != cfg {
            return Err(TrainError::invalid(
                "--resume",
                "the config differs from the one the run was started with; resume with the same config and --set values",
            ));
        }
        if started_fresh {
            log::RunLog::remove(out)?;
        }
    } else {
        // A run of another config replaces the folder's: its checkpoint and results go
        // first, so that a failure before this run's first checkpoint never leaves them beside
        // a config they were not made with (a resume or an evaluation would take them for
        // this run's). A rerun of the same config keeps them until its own replace them.
        let same = config_path.exists() && saved().is_ok_and(|saved| &saved == cfg);
        if !same {
            for name in RUN_OUTPUTS {
                remove_if_present(&out.join(name))?;
            }
        }
        unioma_io::write_atomic(&config_path, cfg.to_toml().as_bytes())?;
        log::RunLog::remove(out)?;
    }
    Ok(started_fresh)
}

/// What a run writes besides its config and log: removed when a run of another config
/// starts in the folder.
const RUN_OUTPUTS: [&str; 3] = [checkpoint::FILE, "summary.json", "eval-test.json"];

fn remove_if_present(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            Err(TrainError::io(path, "removing", e))
        }
        _ => Ok(()),
    }
}

/// The model of the run's seed, its parameters drawn on the CPU whatever the device (one seed
/// gives one model on every backend, each backend having its own random stream), then forked
/// onto `target`.
fn draw_model(cfg: &TrainConfig, data: &RunData, fuses: bool, target: &Device) -> Result<Model> {
    let draw = crate::device::open(ComputeDevice::Cpu)?;
    // The backend's seeded stream is one per process: trainers built side by side
    // (`experiment --jobs J`, parallel tests) would interleave their draws.
    let one = INIT.lock().unwrap_or_else(|e| e.into_inner());
    draw.seed(cfg.seed);
    let model = Model::new(
        &data.specs,
        &cfg.model,
        cfg.objective.temperature,
        fuses,
        &draw.autodiff(),
    )?;
    // burn initialises parameters lazily, on first use: draw them all now, in the module's
    // order, so that neither another trainer nor an evaluation before the first step changes
    // what they are.
    drop(model.clone().into_record());
    drop(one);
    Ok(if cfg.optim.device == ComputeDevice::Cpu {
        model
    } else {
        // `fork`, not `to_device`: the parameters become leaves of the target's graph.
        model.fork(&target.clone().autodiff())
    })
}

/// The key of the dataset's fingerprint among a checkpoint's recorded inputs.
const DATASET_INPUT: &str = "dataset";

/// The key of the config's CRC-32 among a checkpoint's recorded inputs: a `config.toml`
/// edited after training (another objective whose weights still fit) is refused instead of
/// evaluated or resumed under a name it was not trained with.
const CONFIG_INPUT: &str = "config";

/// What the run's weights depend on: CRC-32 of its config and of its fitted TCK files (none
/// without the TCK) and the dataset folder's fingerprint (none for the built-in data).
fn recorded_inputs(
    cfg: &TrainConfig,
    data: &RunData,
    out: &Path,
) -> Result<std::collections::BTreeMap<String, String>> {
    let mut sums = if cfg.structure.series_kernel == SeriesKernel::Tck {
        features::tck_checksums(out, data)?
    } else {
        Default::default()
    };
    if let Some(f) = &data.fingerprint {
        sums.insert(DATASET_INPUT.to_string(), f.clone());
    }
    sums.insert(
        CONFIG_INPUT.to_string(),
        unioma_io::digest::crc32_hex(cfg.to_toml().as_bytes()),
    );
    Ok(sums)
}

/// The state, weights and optimiser of the run's checkpoint, after checking that the fitted
/// TCKs are the ones it was trained with.
fn restore(
    cfg: &TrainConfig,
    data: &RunData,
    out: &Path,
    model: Model,
    optim: ModuleOptimizer,
) -> Result<(TrainState, Model, ModuleOptimizer)> {
    let tck_sums = recorded_inputs(cfg, data, out)?;
    let (state, model, optim) = checkpoint::load(&out.join(checkpoint::FILE), model, optim)?;
    if let Some((name, sum)) = state
        .inputs
        .iter()
        .find(|(name, sum)| tck_sums.get(*name) != Some(*sum))
    {
        let now = tck_sums.get(name).map_or("missing", String::as_str);
        if name == CONFIG_INPUT {
            return Err(TrainError::invalid(
                "config.toml",
                format!(
                    "{} is not the config the run was trained with (its checkpoint records CRC-32 {sum}, the config gives {now}): edited since; restore it, or train the run again",
                    out.join("config.toml").display()
                ),
            ));
        }
        if name == DATASET_INPUT {
            return Err(TrainError::invalid(
                "data.dir",
                format!(
                    "the dataset changed since the run was trained on it (fingerprint {sum}, now {now}); evaluate or resume it on the data it was trained on, or train it again"
                ),
            ));
        }
        return Err(TrainError::Corrupt {
            path: out.join(name),
            what: format!(
                "the fitted TCK changed since the checkpoint (recorded CRC-32 {sum}, now {now}); start the run again"
            ),
        });
    }
    Ok((state, model, optim))
}
