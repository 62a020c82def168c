//! One optimiser step: stage 1 beside the encoders (or prefetched by the step before), the
//! loss with its GW term, the backward pass, AdamW and lambda's own update.

use std::sync::Arc;
use std::time::Instant;

use burn::optim::GradientsParams;
use burn::tensor::Device;
use ndarray::ArrayD;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use unioma_data::ModalitySpec;

use super::{install, PhaseTimes, Trainer};
use crate::error::{Result, TrainError};
use crate::host::values;
use crate::loss::{BatchLoss, Forward, LossParts};
use crate::model::BatchTensors;
use crate::structure::{InputFeatures, Stage1, StructureOptions};

/// Stage 1 of the batch of step `step`, computed beside the step before it.
pub(super) struct Prefetch {
    step: u64,
    handle: std::thread::JoinHandle<Result<Stage1>>,
}

/// [`stage1`] of `batch`: on `pool` when its modalities are solved in parallel, else on the
/// calling thread (its own, beside the step), holding none of the pool's threads.
pub(super) fn placed_stage1(
    pool: Option<&rayon::ThreadPool>,
    features: &[InputFeatures],
    specs: &[ModalitySpec],
    opts: &StructureOptions,
    batch: &unioma_data::Batch,
    lambda: &[f64],
) -> Result<Stage1> {
    let run = || opts.stage1(features, specs, batch, lambda);
    if opts.parallel {
        install(pool, run)
    } else {
        run()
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
    /// Each modality's standardised inputs of `batch` on `device`.
    pub(super) fn inputs(
        &self,
        batch: &unioma_data::Batch,
        device: &Device,
    ) -> Vec<burn::tensor::Tensor<2>> {
        self.data
            .specs
            .iter()
            .zip(&self.scalers)
            .map(|(s, sc)| sc.tensor(&batch.modalities[&s.name], device))
            .collect()
    }

    /// The batch on `device`: standardised inputs and, for a fusing objective, two augmented
    /// views drawn from `rng`.
    pub(super) fn tensors(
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
            let (opts, pool) = (self.settings.structure.clone(), self.pool.clone());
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
        let lambda_grad = self.take_lambda_gradient(&mut grads, alpha);
        self.model = self.optim.step(lr, self.model.clone(), grads);
        self.step_lambda(lambda_grad, alpha);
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
}
