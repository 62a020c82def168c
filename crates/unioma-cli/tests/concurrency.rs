//! Nothing lost, nothing run twice: two writers of one folder, and a run killed at any step
//! and resumed.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod support;
use support::{ok, s, unioma, TINY_TRAIN};

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_unioma"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start unioma")
}

/// The step numbers of `log.jsonl` in order, every line checked to be valid JSON.
fn logged_steps(run: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(run.join("log.jsonl")).unwrap_or_default();
    text.lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("a valid JSON line"))
        .filter(|v| v["kind"] == "step")
        .map(|v| v["step"].as_u64().unwrap())
        .collect()
}

/// Waits until `run`'s log has at least `n` step lines (or `child` ended).
fn wait_for_steps(run: &Path, n: usize, child: &mut Child) {
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(120) {
        if child.try_wait().unwrap().is_some() {
            return;
        }
        let lines = std::fs::read_to_string(run.join("log.jsonl"))
            .map(|t| t.matches("\"kind\":\"step\"").count())
            .unwrap_or(0);
        if lines >= n {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("no {n} steps in two minutes");
}

/// The summary without what differs between identical runs (timings, the folder).
fn summary(run: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("out");
    for e in v["epochs"].as_array_mut().unwrap() {
        let e = e.as_object_mut().unwrap();
        e.remove("seconds");
        e.remove("samples_per_second");
    }
    v
}

#[test]
fn a_second_train_into_a_folder_in_use_is_refused_and_the_first_run_is_intact() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut args = vec!["train", "--out", s(&run), "--no-eval"];
    args.extend_from_slice(&TINY_TRAIN);
    args.extend(["--set", "optim.epochs=6", "--set", "seed=3"]);
    let mut first = spawn(&args);
    wait_for_steps(&run, 2, &mut first);
    assert!(
        first.try_wait().unwrap().is_none(),
        "the first run ended too soon"
    );
    let second = unioma(&args);
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(
        err.contains("in use by another unioma process")
            && err.contains(&format!("pid {}", first.id())),
        "{err}"
    );
    let out = first.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Every step once, in order, every line valid: the second writer wrote nothing.
    let steps = logged_steps(&run);
    assert_eq!(steps, (0..steps.len() as u64).collect::<Vec<_>>());
    assert_eq!(summary(&run)["steps"], steps.len());
    // Released at the end: the folder can be written again.
    ok(&unioma(&args));
}

#[test]
fn two_experiments_into_one_folder_train_no_cell_twice() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("grid.toml");
    std::fs::write(
        &file,
        "name = \"two\"\nseeds = 3\nmethods = [\"pairwise\", \"pairwise+gw\"]\n\
         [train]\noptim = { epochs = 2, batch_size = 32 }\n\
         structure = { series_kernel = \"rbf\" }\n\
         [[datasets]]\nname = \"push\"\nset = [\"data.builtin.samples=400\"]\n",
    )
    .unwrap();
    let out = dir.path().join("exp");
    let args = ["experiment", s(&file), "--out", s(&out)];
    let (a, b) = (spawn(&args), spawn(&args));
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    let mut ran = 0;
    for o in [&a, &b] {
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{text}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        ran += text
            .split_whitespace()
            .next()
            .and_then(|n| n.parse::<usize>().ok())
            .unwrap_or_else(|| panic!("{text}"));
    }
    assert_eq!(
        ran, 6,
        "each of the 6 cells trained exactly once between the two"
    );
    let cells: Vec<PathBuf> = ["pairwise", "pairwise_plus_gw"]
        .iter()
        .flat_map(|m| (0..3).map(move |k| PathBuf::from(m).join(format!("seed-{k}"))))
        .collect();
    for c in &cells {
        let cell = out.join("push").join(c);
        assert!(cell.join("eval.json").exists(), "{}", cell.display());
        let steps = logged_steps(&cell);
        assert_eq!(steps, (0..steps.len() as u64).collect::<Vec<_>>());
    }
    // A third run finds every cell finished.
    let again = ok(&unioma(&args));
    assert!(again.contains("0 cells run, 6 already finished"), "{again}");
}

#[test]
fn a_run_killed_at_any_step_resumes_to_the_uninterrupted_result_with_every_step_logged_once() {
    let dir = tempfile::tempdir().unwrap();
    let base = |run: &Path| {
        let mut v: Vec<String> = ["train", "--out", s(run), "--no-eval"]
            .iter()
            .map(|a| a.to_string())
            .collect();
        v.extend(TINY_TRAIN.iter().map(|a| a.to_string()));
        v.extend(
            [
                "--set",
                "optim.epochs=3",
                "--set",
                "log.checkpoint_every=4",
                "--set",
                "seed=9",
            ]
            .iter()
            .map(|a| a.to_string()),
        );
        v
    };
    let whole = dir.path().join("whole");
    let args = base(&whole);
    ok(&unioma(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    ));
    let expected = summary(&whole);
    let total = logged_steps(&whole).len();
    // Kill points before the first checkpoint, between checkpoints, and in a later epoch.
    for kill_at in [2, 6, total * 2 / 3] {
        let run = dir.path().join(format!("killed-{kill_at}"));
        let args = base(&run);
        let argv: Vec<&str> = args.iter().map(String::as_str).collect();
        let mut child = spawn(&argv);
        wait_for_steps(&run, kill_at, &mut child);
        let _ = child.kill();
        let _ = child.wait();
        let mut resume = argv.clone();
        resume.push("--resume");
        ok(&unioma(&resume));
        let steps = logged_steps(&run);
        assert_eq!(
            steps,
            (0..total as u64).collect::<Vec<_>>(),
            "killed after {kill_at} steps"
        );
        assert_eq!(summary(&run), expected, "killed after {kill_at} steps");
    }
}

#[test]
fn the_emitted_slurm_script_runs_every_cell_from_another_folder_and_never_runs_a_path() {
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path().join("project");
    std::fs::create_dir(&home).unwrap();
    std::fs::write(
        home.join("my grid.toml"),
        "name = \"s\"\nseeds = 2\nmethods = [\"pairwise\"]\n\
         [train]\noptim = { epochs = 1, batch_size = 32 }\n\
         [[datasets]]\nname = \"push\"\nset = [\"data.builtin.samples=400\"]\n",
    )
    .unwrap();
    // Relative paths, a space and a command substitution in the folder's name.
    let out_name = "exp $(touch INJECTED) 'q'";
    let emitted = Command::new(env!("CARGO_BIN_EXE_unioma"))
        .current_dir(&home)
        .args([
            "--memory-budget",
            "3G",
            "experiment",
            "my grid.toml",
            "--out",
            out_name,
            "--emit-slurm",
            "--set",
            "structure.series_kernel=rbf",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&emitted.stdout);
    assert!(
        emitted.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&emitted.stderr)
    );
    assert!(text.contains("2 cells"), "{text}");
    let out = home.join(out_name);
    let script = out.join("slurm.sh");
    let body = std::fs::read_to_string(&script).unwrap();
    assert!(
        body.contains("--memory-budget 3221225472")
            && body.contains("--set 'structure.series_kernel=rbf'")
            && body.contains(&format!(
                "#SBATCH --output=\"{}/slurm-%A_%a.log\"",
                out.display()
            )),
        "{body}"
    );
    // A stand-in for sbatch: every array task of the script, run from another folder.
    let elsewhere = dir.path().join("elsewhere");
    std::fs::create_dir(&elsewhere).unwrap();
    let sbatch = dir.path().join("sbatch");
    std::fs::write(
        &sbatch,
        "#!/bin/bash\nset -e\nlast=$(sed -n 's/^#SBATCH --array=0-\\([0-9]*\\)$/\\1/p' \"$1\")\n\
         for i in $(seq 0 \"$last\"); do SLURM_ARRAY_TASK_ID=$i bash \"$1\"; done\n",
    )
    .unwrap();
    let run = Command::new("bash")
        .current_dir(&elsewhere)
        .arg(&sbatch)
        .arg(&script)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    for k in 0..2 {
        assert!(out
            .join(format!("push/pairwise/seed-{k}/eval.json"))
            .exists());
    }
    for d in [&home, &elsewhere, &out, &dir.path().to_path_buf()] {
        assert!(!d.join("INJECTED").exists(), "a path was run as a command");
    }
}
