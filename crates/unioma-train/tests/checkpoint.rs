//! Checkpoint integrity: every single-bit flip, the complement of every byte and every
//! truncation of a small checkpoint is refused with a typed error (never a panic, never a
//! resume with other weights); an edited state with a recomputed checksum is refused by the
//! state checks; a run killed before its first checkpoint (during the TCK fit) resumes.
//! Counts are printed (`cargo test --release -p unioma-train --test checkpoint -- --nocapture`).

mod support;

use std::panic::{catch_unwind, AssertUnwindSafe};

use unioma_train::trainer::Trainer;
use unioma_train::{TrainConfig, TrainError};

const TINY: &[&str] = &[
    "data.builtin.samples=200",
    "optim.batch_size=32",
    "optim.epochs=2",
    "model.embed_dim=4",
    "model.width=4",
    "model.head_hidden=4",
    "structure.series_kernel=rbf",
];

fn tiny(extra: &[&str]) -> TrainConfig {
    support::config(TINY, extra)
}

#[test]
fn every_flip_and_truncation_of_a_checkpoint_is_refused() {
    let t0 = std::time::Instant::now();
    let cfg = tiny(&[]);
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    Trainer::new(cfg.clone(), &run, false)
        .unwrap()
        .run(Some(3))
        .unwrap();
    let path = run.join("checkpoint.bin");
    let good = std::fs::read(&path).unwrap();
    let t = Trainer::new(cfg.clone(), &run, true).unwrap();
    assert_eq!(t.check_checkpoint_bytes(&good).unwrap().step, 3);
    let mut refused = 0usize;
    let mut check = |k: usize, bytes: &[u8]| {
        let r = catch_unwind(AssertUnwindSafe(|| t.check_checkpoint_bytes(bytes)))
            .unwrap_or_else(|_| panic!("loading panicked on a corruption at byte {k}"));
        match r {
            Err(TrainError::Corrupt { path: p, .. }) => assert_eq!(p, path),
            Err(e) => panic!("byte {k}: not a Corrupt error: {e}"),
            Ok(s) => panic!(
                "byte {k}: a damaged checkpoint was accepted (step {})",
                s.step
            ),
        }
        refused += 1;
    };
    let mut b = good.clone();
    for k in 0..good.len() {
        for mask in [1u8, 2, 4, 8, 16, 32, 64, 128, 255] {
            b[k] = good[k] ^ mask;
            check(k, &b);
        }
        b[k] = good[k];
    }
    for cut in 0..good.len() {
        check(cut, &good[..cut]);
    }
    assert_eq!(refused, good.len() * 10);
    println!(
        "corruption sweep: checkpoint.bin ({} bytes): {refused} corruptions (8 bit flips and the complement of every byte, every truncation), {refused} refused, 0 accepted; {:.2} s",
        good.len(),
        t0.elapsed().as_secs_f64()
    );
    // Behind the checksum: damage re-sealed with a valid checksum (as a forger, or a bug
    // writing the file, would) reaches the parsers and burn's record loaders. The first
    // 2 KiB of each part (the state JSON and the record headers) are complemented byte by
    // byte: each is refused or loads, and nothing panics out of the loader.
    let (_, payload) = unioma_io::envelope::open("c".as_ref(), &good, b"UNIOMACK", &[2]).unwrap();
    let mut starts = Vec::new();
    let mut at = 0usize;
    for _ in 0..3 {
        let len = u64::from_le_bytes(payload[at..at + 8].try_into().unwrap()) as usize;
        starts.push((at, (at + 8 + len).min(at + 8 + 2048)));
        at += 8 + len;
    }
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let (mut typed, mut loaded) = (0usize, 0usize);
    let mut p = payload.to_vec();
    for (from, to) in starts {
        for k in from..to {
            p[k] ^= 0xff;
            let sealed = unioma_io::envelope::seal(b"UNIOMACK", 2, &p);
            let r = catch_unwind(AssertUnwindSafe(|| t.check_checkpoint_bytes(&sealed)));
            p[k] ^= 0xff;
            match r {
                Ok(Err(_)) => typed += 1,
                Ok(Ok(_)) => loaded += 1,
                Err(_) => {
                    std::panic::set_hook(hook);
                    panic!("payload byte {k}: a panic escaped the checkpoint loader");
                }
            }
        }
    }
    std::panic::set_hook(hook);
    assert!(typed > 0);
    println!(
        "re-sealed payload sweep (state and record headers, checksum recomputed): {} corruptions, {typed} typed errors, {loaded} loaded (value bytes), 0 panics",
        typed + loaded
    );
    // On disk: a resume and an evaluation refuse the damaged file, naming it (the trainer
    // above holds the run folder's lock: released first).
    drop(t);
    let mut bad = good.clone();
    bad[good.len() / 2] ^= 0x10;
    std::fs::write(&path, &bad).unwrap();
    let e = Trainer::new(cfg.clone(), &run, true)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("checkpoint.bin") && e.contains("checksum"),
        "{e}"
    );
    let e = Trainer::open(&run).err().unwrap().to_string();
    assert!(e.contains("checksum"), "{e}");
}

/// Re-seals `good` with its state JSON edited by `edit`.
fn reseal(good: &[u8], edit: impl Fn(&mut serde_json::Value)) -> Vec<u8> {
    let (_, payload) = unioma_io::envelope::open("c".as_ref(), good, b"UNIOMACK", &[2]).unwrap();
    let len = u64::from_le_bytes(payload[..8].try_into().unwrap()) as usize;
    let mut state: serde_json::Value = serde_json::from_slice(&payload[8..8 + len]).unwrap();
    edit(&mut state);
    let s = serde_json::to_vec(&state).unwrap();
    let mut p = (s.len() as u64).to_le_bytes().to_vec();
    p.extend_from_slice(&s);
    p.extend_from_slice(&payload[8 + len..]);
    unioma_io::envelope::seal(b"UNIOMACK", 2, &p)
}

#[test]
fn edited_states_are_refused_and_a_kill_before_the_first_checkpoint_resumes() {
    let cfg = tiny(&[
        "structure.series_kernel=tck",
        "structure.tck_randomisations=2",
        "structure.tck_components=4",
    ]);
    let dir = tempfile::tempdir().unwrap();
    let full_dir = dir.path().join("full");
    let mut full = Trainer::new(cfg.clone(), &full_dir, false).unwrap();
    full.run(None).unwrap();
    let good = std::fs::read(full_dir.join("checkpoint.bin")).unwrap();
    for (what, edit, needle) in [
        (
            "epoch 99",
            Box::new(|s: &mut serde_json::Value| s["epoch"] = 99.into())
                as Box<dyn Fn(&mut serde_json::Value)>,
            "beyond the schedule",
        ),
        (
            "step",
            Box::new(|s: &mut serde_json::Value| s["step"] = 5.into()),
            "step 5",
        ),
        (
            "seed",
            Box::new(|s: &mut serde_json::Value| s["seed"] = 7.into()),
            "seed 7",
        ),
        (
            "records",
            Box::new(|s: &mut serde_json::Value| {
                s["epoch"] = 1.into();
                let per = s["step"].as_u64().unwrap() / 2;
                s["step"] = per.into();
            }),
            "epoch records",
        ),
    ] {
        let e = full
            .check_checkpoint_bytes(&reseal(&good, edit))
            .unwrap_err()
            .to_string();
        assert!(e.contains(needle), "{what}: {e}");
    }
    // A format-1 file (no checksum) is refused, saying why.
    let mut legacy = b"UNIOMAC1".to_vec();
    legacy.extend_from_slice(&good[24..]);
    let e = full
        .check_checkpoint_bytes(&legacy)
        .unwrap_err()
        .to_string();
    assert!(e.contains("format 1"), "{e}");
    // Its folder is opened again below: the lock released, its embeddings kept.
    let full_embeddings = support::test_embeddings(&full);
    drop(full);

    // A fitted TCK file edited after the checkpoint (one digit) is refused on resume.
    let tck = full_dir.join("tck-force.json");
    let text = std::fs::read_to_string(&tck).unwrap();
    // A fraction digit of a mixture weight, so the JSON still parses and the model loads.
    let theta = text.find("\"theta\"").unwrap();
    let at = theta + text[theta..].find('.').unwrap() + 2;
    let mut edited = text.clone().into_bytes();
    edited[at] = if edited[at] == b'9' {
        b'8'
    } else {
        edited[at] + 1
    };
    std::fs::write(&tck, &edited).unwrap();
    let e = Trainer::new(cfg.clone(), &full_dir, true)
        .err()
        .unwrap()
        .to_string();
    // Caught by the file's digest (and, without it, by the checkpoint's record).
    assert!(
        e.contains("tck-force.json") && (e.contains("edited") || e.contains("changed")),
        "{e}"
    );
    std::fs::write(&tck, &text).unwrap();
    Trainer::new(cfg.clone(), &full_dir, true).unwrap();

    // Killed during the TCK fit: config.toml written, no fitted model, no checkpoint.
    let part = dir.path().join("part");
    std::fs::create_dir(&part).unwrap();
    std::fs::write(part.join("config.toml"), cfg.to_toml()).unwrap();
    let mut resumed = Trainer::new(cfg.clone(), &part, true).unwrap();
    assert_eq!(resumed.state.step, 0);
    resumed.run(None).unwrap();
    support::assert_runs_agree(
        &support::test_embeddings(&resumed),
        &full_embeddings,
        "weights after the resume",
    );
    // Evaluation still needs a checkpoint.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    std::fs::write(empty.join("config.toml"), cfg.to_toml()).unwrap();
    assert!(matches!(
        Trainer::open(&empty),
        Err(TrainError::NoCheckpoint { .. })
    ));
}
