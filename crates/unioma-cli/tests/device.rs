//! `optim.device`: a device the binary or the machine lacks is a clear error before anything is
//! written; with the `gpu` feature, a run on wgpu (lavapipe in the test command) trains,
//! evaluates and agrees with the same seed on the CPU within f32 tolerances.

use std::path::Path;

mod support;
use support::{s, unioma, TINY_TRAIN};

/// The tiny schedule at seed 3, without the progress bar.
const RUN: [&str; 4] = ["--set", "seed=3", "--set", "log.progress=false"];

fn train(out: &Path, device: &str) -> std::process::Output {
    let set = format!("optim.device={device}");
    let mut args = vec!["train", "--out", s(out), "--set", &set];
    args.extend_from_slice(&TINY_TRAIN);
    args.extend_from_slice(&RUN);
    unioma(&args)
}

/// The device error: a failing exit status, a message naming the key and what is missing, no panic,
/// nothing written.
fn refused(out: &Path, device: &str, missing: &str) {
    let r = train(out, device);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success(), "{device} trained: {err}");
    assert!(
        err.contains(&format!("optim.device = \"{device}\"")) && err.contains(missing),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.exists(), "{} was written", out.display());
}

#[test]
fn cuda_on_a_machine_or_build_without_it_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    // Built without the feature the error says how to rebuild; built with it, a machine
    // without the driver gets the runtime's reason. Either way it names the device.
    let missing = if cfg!(feature = "cuda") {
        "cuda"
    } else {
        "--features cuda"
    };
    refused(&dir.path().join("run"), "cuda", missing);
}

#[cfg(not(feature = "gpu"))]
#[test]
fn wgpu_in_a_build_without_the_gpu_feature_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    refused(&dir.path().join("run"), "wgpu", "--features gpu");
}

#[cfg(feature = "gpu")]
#[test]
fn one_seed_on_cpu_and_wgpu_gives_the_same_lambda_and_scores_within_f32_tolerance() {
    let dir = tempfile::tempdir().unwrap();
    let read = |run: &Path, file: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(run.join(file)).unwrap()).unwrap()
    };
    let mut reports = Vec::new();
    for device in ["cpu", "wgpu"] {
        let run = dir.path().join(device);
        let out = train(&run, device);
        support::ok(&out);
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(&format!("on {device},")),
            "the run does not say its device"
        );
        reports.push((read(&run, "summary.json"), read(&run, "eval-test.json")));
    }
    let ((sc, ec), (sg, eg)) = (&reports[0], &reports[1]);
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    let list =
        |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(f).collect() };
    // Measured on lavapipe at the defaults: lambda within 3e-7 (it moves fast: plain steps
    // of size 10), the loss within 5e-8 relative, MSE 7e-7, mAP 6e-7, the same accuracy. The
    // bounds leave room for other adapters' f32 rounding.
    for (a, b) in list(&ec["lambda"]).iter().zip(list(&eg["lambda"])) {
        assert!((a - b).abs() < 1e-5, "lambda {a} vs {b}");
    }
    let last = |s: &serde_json::Value| {
        f(&s["epochs"].as_array().unwrap().last().unwrap()["val_contrastive"])
    };
    assert!(
        (last(sc) - last(sg)).abs() < 1e-5 * last(sc).abs(),
        "validation loss {} vs {}",
        last(sc),
        last(sg)
    );
    let mse = |e: &serde_json::Value| f(&e["regression"]["object_next"]["mse"]);
    assert!(
        (mse(ec) - mse(eg)).abs() < 1e-3 * mse(ec),
        "MSE {} vs {}",
        mse(ec),
        mse(eg)
    );
    let acc = |e: &serde_json::Value| f(&e["classification"]["contact_next"]);
    // One test sample on a decision boundary may flip (about 1.1 points of 90).
    assert!(
        (acc(ec) - acc(eg)).abs() < 2.0,
        "accuracy {} vs {}",
        acc(ec),
        acc(eg)
    );
    let map = |e: &serde_json::Value| {
        let r = list(
            &e["retrieval"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x["map"].clone())
                .collect::<serde_json::Value>(),
        );
        r.iter().sum::<f64>() / r.len() as f64
    };
    assert!(
        (map(ec) - map(eg)).abs() < 1e-3,
        "mAP {} vs {}",
        map(ec),
        map(eg)
    );
}
