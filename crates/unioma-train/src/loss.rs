//! The loss of one batch (Algorithm 1, stage 2): the objective's contrastive loss and, for a
//! `+gw` method, `alpha * sum_m lambda_m * GW(C*, K_z^m)` with the couplings held fixed
//! (`docs/method.md`). The GW term wraps any [`Objective`]: it only reads the embeddings the
//! objective shares through [`ObjectiveBatch`].

use burn::tensor::activation::{log_softmax, softmax};
use std::sync::Mutex;
use std::time::Instant;

use burn::tensor::Tensor;
use ndarray::Array2;
use rand_chacha::ChaCha8Rng;
use unioma_data::ModalitySpec;

use crate::config::{ObjectiveConfig, TrainConfig};
use crate::error::{Result, TrainError};
use crate::host::values;
use crate::model::{BatchTensors, Model};
use crate::objectives::{Objective, ObjectiveBatch, ObjectiveLoss};
use crate::structure::{detach_one, graph_terms, ot_error, HostTerm, Stage1, StructureOptions};

/// The settings of the loss: `[objective]` (temperature, lambda's learning and entropy
/// weight) and `[structure]` with where stage 1 runs.
#[derive(Debug, Clone)]
pub struct LossSettings {
    /// The `[objective]` section.
    pub objective: ObjectiveConfig,
    /// Kernels and solver options of the GW term.
    pub structure: StructureOptions,
}

impl LossSettings {
    /// The settings of a config.
    pub fn of(cfg: &TrainConfig) -> Self {
        LossSettings {
            objective: cfg.objective.clone(),
            structure: StructureOptions::of(&cfg.structure),
        }
    }
}

/// The loss of one batch and its parts; [`LossParts::total`] weighs them.
pub struct LossParts {
    /// The objective's loss (with its OT term), in the graph.
    pub objective: Tensor<1>,
    /// The GW term per unit alpha, `sum lambda_m d_m` (+ `tau sum lambda_m ln lambda_m`), in
    /// the graph; `None` without the GW term.
    pub structural: Option<Tensor<1>>,
    /// Contrastive part.
    pub contrastive: f64,
    /// Pairwise-OT term (0 unless pairwise-ot).
    pub ot: f64,
    /// `d_m` per modality, computed on the host in f64 (empty without the GW term).
    pub gw: Vec<f64>,
    /// lambda used.
    pub lambda: Vec<f64>,
}

impl LossParts {
    /// `L_c + alpha * structural`, in the graph.
    pub fn total(&self, alpha: f64) -> Tensor<1> {
        match &self.structural {
            Some(s) => self.objective.clone() + s.clone().mul_scalar(alpha),
            None => self.objective.clone(),
        }
    }

    /// `sum lambda_m d_m` from the values (what `alpha_scale = relative` compares with `L_c`).
    pub fn weighted_gw(&self) -> f64 {
        self.gw.iter().zip(&self.lambda).map(|(d, l)| d * l).sum()
    }
}

/// Seconds the forward pass of a batch spent on the GW term beside the encoders and the loss.
#[derive(Debug, Clone, Copy, Default)]
pub struct ForwardTimes {
    /// The GW worker's wait for stage 1 (beside the encoders).
    pub stage1_wait: f64,
    /// Copies across the device boundary: the embeddings up, the GW gradients down (after the
    /// device finished each encoder's work, which counts as forward time).
    pub transfer: f64,
    /// The GW worker's time from stage 1's end to its last host term, beside the encoders and
    /// the objective's loss.
    pub couplings: f64,
    /// Waiting for that work after the objective's loss.
    pub couplings_wait: f64,
}

/// What [`BatchLoss::forward`] returns.
pub struct Forward {
    /// The loss and its parts.
    pub parts: LossParts,
    /// Stage 1 of the batch, when the GW term was computed.
    pub stage1: Option<Stage1>,
    /// Where the GW term's time went.
    pub times: ForwardTimes,
}

/// What the loss of a batch is computed with: the model, the objective, the modalities and the
/// settings, and the rayon pool of the GW terms' host work (`None`: the global one).
pub struct BatchLoss<'a> {
    /// The model.
    pub model: &'a Model,
    /// The objective.
    pub objective: &'a dyn Objective,
    /// The modalities, in model order.
    pub specs: &'a [ModalitySpec],
    /// The loss settings.
    pub settings: &'a LossSettings,
    /// Pool of the GW terms' host work.
    pub pool: Option<&'a rayon::ThreadPool>,
}

impl BatchLoss<'_> {
    /// The loss of one batch: the objective's, and with `stage1` (which yields the batch's
    /// consensus `C*`) the GW term `sum_m lambda_m d_m`.
    ///
    /// The order hides the GW work behind the graph: a worker thread waits for `stage1` (which
    /// the caller computes beside this step, or had prefetched) while the encoders run, and
    /// takes each modality's embeddings as soon as its encoder finished; their host work
    /// ([`host_term`]: `K_z^m`, the coupling, value and gradient) runs on the pool while the
    /// next encoders and then the objective's loss build on this thread. The graph takes one
    /// product per modality ([`graph_terms`]).
    pub fn forward(
        &self,
        inputs: &BatchTensors,
        rng: &mut ChaCha8Rng,
        stage1: Option<impl FnOnce() -> Result<Stage1> + Send>,
    ) -> Result<Forward> {
        let (model, settings) = (self.model, self.settings);
        let log_scale = if settings.objective.learn_temperature {
            model.log_scale.val()
        } else {
            model.log_scale.val().detach()
        };
        let batch = ObjectiveBatch::new(
            model,
            inputs,
            self.specs,
            (log_scale, settings.objective.max_logit_scale),
            settings.objective.temperature,
        );
        let mut times = ForwardTimes::default();
        let Some(stage1) = stage1 else {
            let loss = self.objective.loss(&batch, rng);
            let parts = parts(&batch, loss, None, settings);
            return Ok(Forward {
                parts,
                stage1: None,
                times,
            });
        };
        let (rows, opts, pool) = (&inputs.rows, &settings.structure, self.pool);
        let (tx, rx) = std::sync::mpsc::channel::<(usize, Array2<f64>)>();
        let (zn, loss, worked) = std::thread::scope(|scope| {
            let worker = scope.spawn(move || host_worker(stage1, rx, rows, opts, pool));
            let mut read = Ok(());
            let zn = batch.normalised_each(|m, z| {
                // On a GPU this waits for the encoder (forward time); a failed device shows here.
                match z.device().sync() {
                    Ok(()) => {
                        let t = Instant::now();
                        let host = detach_one(z);
                        times.transfer += t.elapsed().as_secs_f64();
                        // A worker that stopped early (stage 1 failed) reports why on join.
                        let _ = tx.send((m, host));
                    }
                    Err(e) if read.is_ok() => {
                        read = Err(TrainError::Device {
                            device: format!("{:?}", z.device()),
                            reason: format!("the encoders' work failed: {e:?}"),
                        })
                    }
                    Err(_) => {}
                }
            });
            drop(tx);
            let loss = self.objective.loss(&batch, rng);
            let t = Instant::now();
            let worked = worker.join().expect("the GW worker does not panic");
            times.couplings_wait = t.elapsed().as_secs_f64();
            (read.map(|()| zn), loss, worked)
        });
        let zn = zn?;
        let Worked {
            stage1,
            terms: host,
            stage1_wait,
            busy,
        } = worked?;
        times.stage1_wait = stage1_wait;
        times.couplings = busy;
        let t = Instant::now();
        let terms = graph_terms(zn, &host);
        times.transfer += t.elapsed().as_secs_f64();
        let gw = host.iter().map(|h| h.value).collect();
        let parts = parts(&batch, loss, Some((terms, gw)), settings);
        Ok(Forward {
            parts,
            stage1: Some(stage1),
            times,
        })
    }
}

type Slot = Mutex<Option<Result<HostTerm>>>;

/// Spawns each modality's host term into `scope` as its embeddings arrive on `rx`.
fn spawn_terms<'s>(
    scope: &rayon::Scope<'s>,
    rx: &std::sync::mpsc::Receiver<(usize, Array2<f64>)>,
    slots: &'s [Slot],
    cstar: &'s Array2<f64>,
    rows: &'s [Vec<usize>],
    opts: &'s StructureOptions,
) {
    for (m, z) in rx.iter() {
        let (slot, r) = (&slots[m], &rows[m]);
        scope.spawn(move |_| {
            let term = opts.host_term(cstar, &z, r).map_err(|e| ot_error(m, e));
            *slot.lock().unwrap_or_else(|p| p.into_inner()) = Some(term);
        });
    }
}

/// What the GW worker of a step returns.
struct Worked {
    stage1: Stage1,
    terms: Vec<HostTerm>,
    /// Seconds it waited for stage 1.
    stage1_wait: f64,
    /// Seconds from stage 1's end to the last host term.
    busy: f64,
}

/// The GW worker: waits for stage 1, then computes each modality's host term on `pool` (else
/// rayon's global pool) as its embeddings arrive, in parallel; the results in modality order.
fn host_worker(
    stage1: impl FnOnce() -> Result<Stage1>,
    rx: std::sync::mpsc::Receiver<(usize, Array2<f64>)>,
    rows: &[Vec<usize>],
    opts: &StructureOptions,
    pool: Option<&rayon::ThreadPool>,
) -> Result<Worked> {
    let t = Instant::now();
    let stage1 = stage1()?;
    let stage1_wait = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let cstar = &stage1.cstar;
    let slots: Vec<Slot> = rows.iter().map(|_| Mutex::new(None)).collect();
    // In place: this thread keeps receiving while the pool's threads compute; the scope ends
    // when every spawned term is done.
    match pool {
        Some(p) => p.in_place_scope(|scope| spawn_terms(scope, &rx, &slots, cstar, rows, opts)),
        None => rayon::in_place_scope(|scope| spawn_terms(scope, &rx, &slots, cstar, rows, opts)),
    }
    let terms = slots
        .into_iter()
        .enumerate()
        .map(|(m, s)| {
            s.into_inner()
                .unwrap_or_else(|p| p.into_inner())
                .unwrap_or_else(|| {
                    Err(TrainError::invalid(
                        "structure",
                        format!("modality {m}'s embeddings never reached the GW term"),
                    ))
                })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Worked {
        stage1,
        terms,
        stage1_wait,
        busy: t.elapsed().as_secs_f64(),
    })
}

/// The loss parts from the objective's loss and, when computed, the GW terms (in the graph and
/// their values).
fn parts(
    batch: &ObjectiveBatch<'_>,
    loss: ObjectiveLoss,
    gw_terms: Option<(Vec<Tensor<1>>, Vec<f64>)>,
    settings: &LossSettings,
) -> LossParts {
    let ObjectiveLoss { loss, ot } = loss;
    let contrastive = values(loss.clone().detach())[0];
    let (lambda, structural, gw) = match gw_terms {
        Some((terms, gw)) => {
            // In the graph only here, where the loss consumes it (see `Model::lambda_detached`).
            let lambda_t = batch.model.lambda(settings.objective.learn_lambda);
            let lambda = values(lambda_t.clone().detach());
            let term = (lambda_t * Tensor::cat(terms, 0)).sum();
            let term =
                if settings.objective.learn_lambda && settings.objective.lambda_temperature > 0.0 {
                    let w = batch.model.lambda_logits.val();
                    let neg_entropy = (softmax(w.clone(), 0) * log_softmax(w, 0)).sum();
                    term + neg_entropy.mul_scalar(settings.objective.lambda_temperature)
                } else {
                    term
                };
            (lambda, Some(term), gw)
        }
        None => (
            values(batch.model.lambda_detached(settings.objective.learn_lambda)),
            None,
            Vec::new(),
        ),
    };
    LossParts {
        objective: loss,
        structural,
        contrastive,
        ot,
        gw,
        lambda,
    }
}
