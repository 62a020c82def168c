"""unioma.torch.UniOMA: the trainer's values on the same batch (fixtures written by the Rust
side, crates/unioma-train/tests/torch_parity.rs), resuming from state_dict, refusals, and two
gloo processes against one."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from unioma.torch import UniOMA  # noqa: E402

PARITY = pathlib.Path(__file__).resolve().parents[2] / "unioma-train" / "tests" / "fixtures" / "torch_parity"
CASES = sorted(p.stem for p in PARITY.glob("*.json"))
RTOL = 1e-6


def load(name):
    return json.loads((PARITY / f"{name}.json").read_text())


def module_of(fx, **kw):
    c = fx["config"]
    return UniOMA(
        fx["modalities"],
        input_kernels=fx["input_kinds"],
        alpha=c["alpha"],
        alpha_scale=c["alpha_scale"],
        couplings=c["couplings"],
        barycenter_couplings=c["barycenter_couplings"],
        barycenter_iters=c["barycenter_iters"],
        gw_max_iter=c["gw_max_iter"],
        lambda_lr=c["lambda_lr"],
        lambda_temperature=c["lambda_temperature"],
        embedding_kernel=c["embedding_kernel"],
        embedding_gamma_max=c["embedding_gamma_max"],
        threads=1,
        **kw,
    )


def close(got, want, what):
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    scale = max(float(np.abs(want).max()), 1e-300)
    err = float(np.abs(got - want).max()) / scale
    assert err <= RTOL, f"{what}: relative error {err:.3e}"


def test_the_fixtures_are_there():
    assert len(CASES) >= 5, f"no parity fixtures under {PARITY}"


@pytest.mark.parametrize("host", [True, False], ids=["host-terms", "torch-graph"])
@pytest.mark.parametrize("name", CASES)
def test_loss_parts_and_gradients_are_the_trainers(name, host):
    fx = load(name)
    term = module_of(fx)
    term.host_terms = host
    term.w.copy_(torch.tensor(fx["w"], dtype=torch.float64))
    z = [torch.tensor(e, dtype=torch.float64, requires_grad=True) for e in fx["embeddings"]]
    lc = torch.tensor(fx["contrastive"], dtype=torch.float64)
    out = term(fx["features"], z, lc)
    close(out.cstar, fx["cstar"], "C*")
    close(out.gw, fx["d"], "d_m")
    close(out.weights, fx["lambda"], "lambda")
    close(out.alpha_eff, fx["alpha_eff"], "alpha_eff")
    close(float(out.loss.detach()), fx["loss"], "loss")
    out.loss.backward()
    for m, (zm, g) in enumerate(zip(z, fx["grad_embeddings"])):
        close(zm.grad, g, f"d loss / d z[{m}]")
    close(term.last_w_grad, fx["grad_w"], "d loss / d w")
    close(term.w, fx["w_next"], "w after lambda's step")


def test_precomputed_kernels_give_the_same_term():
    fx = load("solved_solved")
    term = module_of(fx)
    term.input_kernels = ["precomputed"] * 3
    term.w.copy_(torch.tensor(fx["w"], dtype=torch.float64))
    z = [torch.tensor(e, dtype=torch.float64) for e in fx["embeddings"]]
    out = term(fx["input_kernels"], z, fx["contrastive"])
    close(float(out.loss.detach()), fx["loss"], "loss")


def random_batch(seed, n=24, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    x = [torch.randn(n, d, generator=g, dtype=dtype) for d in (5, 3)]
    z = [xi @ torch.randn(xi.shape[1], 4, generator=g, dtype=dtype) + 0.3 * torch.randn(n, 4, generator=g, dtype=dtype) for xi in x]
    return x, z


@pytest.mark.parametrize("kernel", ["rbf", "cosine"])
@pytest.mark.parametrize("couplings", ["pairing", "solved"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_host_terms_equal_the_torch_graph(kernel, couplings, dtype):
    # Stage 2 in one Rust call against the same term as torch expressions: loss, d_m, plans,
    # the embeddings' gradients and lambda's step, on two steps (the second at a learned w).
    results = []
    for host in (True, False):
        term = UniOMA(["a", "b"], couplings=couplings, embedding_kernel=kernel, threads=1)
        term.host_terms = host
        got = []
        for s in range(2):
            x, z = random_batch(10 + s, dtype=dtype)
            z = [zi.clone().requires_grad_() for zi in z]
            o = term(x, z, torch.tensor(3.0, dtype=dtype))
            o.loss.backward()
            got.append((float(o.loss.detach()), o.gw.numpy(), [p.numpy() for p in o.plans], [zi.grad.double().numpy() for zi in z], term.w.numpy().copy()))
        results.append(got)
    tol = 1e-10 if dtype == torch.float64 else 2e-5
    for (lh, dh, ph, gh, wh), (lt, dt, pt, gt, wt) in zip(*results):
        assert abs(lh - lt) <= tol * abs(lt)
        np.testing.assert_allclose(dh, dt, rtol=tol)
        for a, b in zip(ph, pt):
            np.testing.assert_allclose(a, b, atol=1e-12)
        for a, b in zip(gh, gt):
            np.testing.assert_allclose(a, b, rtol=0, atol=tol * np.abs(b).max())
        np.testing.assert_allclose(wh, wt, rtol=0, atol=tol)


def test_the_host_node_differentiates_as_the_graph_beyond_loss_backward():
    # The host path (S as one node, lambda stepped from w's gradient) against the torch graph
    # where a user differentiates `structural` alone, scales the loss, passes L_c as a number
    # with embeddings outside the graph (only lambda learns), or gives L_c of shape (1,).
    def run(host, how):
        term = UniOMA(["a", "b"], threads=1)
        term.host_terms = host
        x, z = random_batch(31)
        z = [zi.clone().requires_grad_(how != "number") for zi in z]
        lc = 2.5 if how == "number" else torch.tensor([2.5] if how == "shape" else 2.5, dtype=torch.float64, requires_grad=True)
        o = term(x, z, lc)
        if how == "structural":
            o.structural.backward()
        elif how == "scaled":
            (3.0 * o.loss).backward()
        else:
            o.loss.sum().backward()
        grads = [] if how == "number" else [zi.grad.numpy() for zi in z]
        lc_grad = None if how == "number" or lc.grad is None else lc.grad.numpy()
        return o.loss.detach().numpy(), tuple(o.loss.shape), o.loss.dtype, grads, lc_grad, term.w.numpy().copy()

    for how in ("structural", "scaled", "number", "shape"):
        (lh, sh, dh, gh, ch, wh), (lt, st, dt, gt, ct, wt) = run(True, how), run(False, how)
        assert (sh, dh) == (st, dt), how
        np.testing.assert_allclose(lh, lt, rtol=1e-12)
        for a, b in zip(gh, gt):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.abs(b).max())
        assert (ch is None) == (ct is None), how
        if ct is not None:
            np.testing.assert_allclose(ch, ct, rtol=1e-12)
        assert not np.array_equal(wh, np.zeros(2)), f"{how}: lambda did not step"
        np.testing.assert_allclose(wh, wt, rtol=0, atol=1e-10)


def test_a_resumed_module_continues_exactly():
    steps = [random_batch(s) for s in range(4)]

    def run(term, batches):
        out = []
        for x, z in batches:
            z = [zi.clone().requires_grad_() for zi in z]
            o = term(x, z, torch.tensor(3.0, dtype=torch.float64))
            o.loss.backward()
            out.append(float(o.loss.detach()))
        return out

    whole = UniOMA(["a", "b"], threads=1)
    losses = run(whole, steps)
    first = UniOMA(["a", "b"], threads=1)
    run(first, steps[:2])
    state = first.state_dict()
    assert set(state) == {"w", "alpha_eff"}
    resumed = UniOMA(["a", "b"], threads=1)
    resumed.load_state_dict(state)
    assert run(resumed, steps[2:]) == losses[2:]
    assert torch.equal(resumed.w, whole.w)
    # lambda moved, and alpha was fixed once.
    assert not torch.equal(whole.w, torch.zeros(2, dtype=torch.float64))
    assert float(whole.alpha_eff) == float(resumed.alpha_eff)


def test_a_prefetched_stage1_uses_lambda_one_step_old_as_the_trainer():
    import copy

    batches = [random_batch(s) for s in range(3)]
    term = UniOMA(["a", "b"], threads=1)
    term.prefetch(batches[0][0])
    seen = [term.w.clone()]  # the w each prefetch saw
    for i, (x, z) in enumerate(batches):
        o = term(x, [zi.clone().requires_grad_() for zi in z], 3.0)
        want = term._stage1(term._host_inputs(x, "cpu"), 24, term._lambda_of(seen[i]))
        np.testing.assert_allclose(o.cstar.numpy(), want, rtol=0, atol=1e-12)
        if i + 1 < len(batches):
            term.prefetch(batches[i + 1][0])  # before this step's lambda update
            seen.append(term.w.clone())
        o.loss.backward()
    assert not torch.equal(seen[0], term.w)
    # A prefetch of other inputs is not used; the module still copies.
    x, z = batches[0]
    term.prefetch(batches[1][0])
    o = term(x, z, 3.0)
    want = term._stage1(term._host_inputs(x, "cpu"), 24, term._lambda_of(term.w))
    np.testing.assert_allclose(o.cstar.numpy(), want, rtol=0, atol=1e-12)
    copy.deepcopy(term)


def test_eval_mode_leaves_lambda_and_alpha_alone():
    x, z = random_batch(0)
    term = UniOMA(["a", "b"], threads=1).eval()
    o = term(x, [zi.requires_grad_() for zi in z], 3.0)
    o.loss.backward()
    assert torch.equal(term.w, torch.zeros(2, dtype=torch.float64))
    assert torch.isnan(term.alpha_eff)
    assert o.alpha_eff > 0


def test_lambda_favours_the_modality_that_matches_the_consensus():
    # Modality b's embeddings are noise: its d_m is the larger, so its weight falls.
    g = torch.Generator().manual_seed(3)
    x = [torch.randn(32, 4, generator=g, dtype=torch.float64) for _ in range(2)]
    x[1] = x[0] + 0.05 * torch.randn(32, 4, generator=g, dtype=torch.float64)
    term = UniOMA(["a", "b"], threads=1)
    for _ in range(5):
        z = [x[0].clone().requires_grad_(), torch.randn(32, 4, generator=g, dtype=torch.float64).requires_grad_()]
        term(x, z, 3.0).loss.backward()
    w = term.modality_weights()
    assert w["a"] > w["b"], w


@pytest.mark.parametrize(
    "change,match",
    [
        (lambda x, z: (x[:1], z[:1]), "built for 2 modalities"),
        (lambda x, z: (x, [z[0], z[1][:10]]), "different batch sizes"),
        (lambda x, z: (x, [z[0], z[1] * float("nan")]), "embeddings of 'b' hold NaN"),
        (lambda x, z: ([x[0], x[1] * float("inf")], z), "inputs of 'b' hold NaN or infinite"),
        (lambda x, z: ([x[0][:5], x[1]], z), "inputs of 'a' has 5 rows"),
        (lambda x, z: ([x[0], x[1][0]], z), "inputs of 'b' must be a 2-d"),
        (lambda x, z: (x, [z[0], z[1][0]]), "embeddings of 'b' must be a float"),
        (lambda x, z: ([x[0], torch.ones(24, 3)], z), "input kernel of 'b'"),
    ],
)
@pytest.mark.parametrize("host", [True, False], ids=["host-terms", "torch-graph"])
def test_bad_input_is_refused_by_name(change, match, host):
    x, z = random_batch(1)
    term = UniOMA(["a", "b"], threads=1)
    term.host_terms = host
    x, z = change(x, z)
    with pytest.raises(ValueError, match=match):
        term(x, z, 3.0)


def test_bad_options_and_contrastive_loss_are_refused():
    with pytest.raises(ValueError, match="unknown couplings 'exact'"):
        UniOMA(["a"], couplings="exact")
    with pytest.raises(ValueError, match="repeated names"):
        UniOMA(["a", "a"])
    with pytest.raises(ValueError, match="unknown modalities"):
        UniOMA(["a"], input_kernels={"b": "tck"})
    with pytest.raises(ValueError, match="unknown input kernel"):
        UniOMA(["a"], input_kernels=["cosine"])
    x, z = random_batch(2)
    with pytest.raises(ValueError, match="contrastive_loss is not finite"):
        UniOMA(["a", "b"])(x, z, float("nan"))
    term = UniOMA(["a", "b"], input_kernels=["precomputed", "rbf"])
    with pytest.raises(ValueError, match="must be 24 x 24"):
        term([torch.eye(23), x[1]], z, 3.0)


def test_non_finite_options_and_losses_are_refused():
    for key in ("alpha", "lambda_lr", "lambda_temperature", "embedding_gamma_max"):
        for bad in (float("nan"), float("inf")):
            with pytest.raises(ValueError, match=f"{key} must be finite"):
                UniOMA(["a", "b"], **{key: bad})
    with pytest.raises(ValueError, match="at most"):
        UniOMA(["a", "b"], threads=10**6)(*random_batch(3), 1.0)
    x, z = random_batch(3)
    z = [t.float() for t in z]
    # Finite in float64, beyond float32: the loss would be inf and every gradient NaN.
    with pytest.raises(ValueError, match="loss is not finite in torch.float32"):
        UniOMA(["a", "b"])(x, z, 1e300)
    with pytest.raises(TypeError, match="inputs of 'a' must be a real"):
        UniOMA(["a", "b"])([x[0].numpy().astype(complex), x[1]], z, 1.0)
    with pytest.raises(ValueError, match="needs .* but the memory budget"):
        big = torch.randn(40000, 3)
        UniOMA(["a", "b"])([big, big], [torch.randn(40000, 4)] * 2, 1.0)


def test_float32_embeddings_give_a_float32_loss_near_the_float64_one():
    fx = load("pairing_solved")
    t64, t32 = module_of(fx), module_of(fx)
    for t in (t64, t32):
        t.w.copy_(torch.tensor(fx["w"], dtype=torch.float64))
    l64 = t64(fx["features"], [torch.tensor(e, dtype=torch.float64) for e in fx["embeddings"]], 2.5).loss
    l32 = t32(fx["features"], [torch.tensor(e, dtype=torch.float32) for e in fx["embeddings"]], 2.5).loss
    assert l32.dtype == torch.float32
    l32, l64 = float(l32.detach()), float(l64.detach())
    assert abs(l32 - l64) <= 1e-5 * abs(l64)


def test_pairing_plans_read_as_a_list_of_identities_and_gradients_keep_their_dtype():
    x, z = random_batch(3, dtype=torch.float32)
    z = [zi.clone().requires_grad_() for zi in z]
    o = UniOMA(["a", "b"], threads=1)(x, z, torch.tensor(3.0))
    n = z[0].shape[0]
    assert len(o.plans) == 2 and len(list(o.plans)) == 2 and len(o.plans[:1]) == 1
    for p in (o.plans[0], o.plans[-1]):
        assert p.dtype == torch.float64 and torch.equal(p, torch.eye(n, dtype=torch.float64) / n)
    o.plans[0].zero_()  # each read is a fresh tensor
    assert torch.equal(o.plans[0], torch.eye(n, dtype=torch.float64) / n)
    with pytest.raises(IndexError):
        o.plans[2]
    o.loss.backward()
    assert all(zi.grad.dtype == torch.float32 and torch.isfinite(zi.grad).all() for zi in z)


def test_stage1_in_one_call_is_the_kernels_and_barycenter_of_the_pieces():
    from unioma import _unioma

    x, _ = random_batch(4)
    feats = [xi.numpy() for xi in x]
    ks = [_unioma.rbf(f, None, False)[0] for f in feats]
    n = ks[0].shape[0]
    w = [0.3, 0.7]
    solved = _unioma.input_consensus(feats, ["rbf", "rbf"], ["a", "b"], n, w, True, 5, 1000, 1)
    want = _unioma.consensus(ks, w, n, 5, 1000, 1, [np.eye(n) / n] * 2)
    np.testing.assert_array_equal(solved, want)
    summed = _unioma.input_consensus([feats[0].astype(np.float32), ks[1]], ["rbf", "precomputed"], ["a", "b"], n, w, False)
    np.testing.assert_allclose(summed, 0.3 * _unioma.rbf(feats[0].astype(np.float32))[0] + 0.7 * ks[1], rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="unknown input kernel 'gauss'"):
        _unioma.input_consensus(feats, ["rbf", "gauss"], ["a", "b"], n, w)
    with pytest.raises(ValueError, match="2 features with 1 kinds"):
        _unioma.input_consensus(feats, ["rbf"], ["a", "b"], n, w)
    with pytest.raises(ValueError, match="0 features"):
        _unioma.input_consensus([], [], [], n, [])
    bad = feats[1].copy()
    bad[2, 1] = np.inf
    with pytest.raises(ValueError, match="inputs of 'b' hold NaN or infinite values"):
        _unioma.input_consensus([feats[0], bad], ["rbf", "rbf"], ["a", "b"], n, w)
    with pytest.raises(ValueError, match="input kernel of 'b' is 3 x 3, but the pairing"):
        _unioma.input_consensus([feats[0], feats[1][:3]], ["rbf", "tck"], ["a", "b"], n, w, False)
    with pytest.raises(ValueError, match="input kernel of 'a'"):
        _unioma.input_consensus([np.ones((n, 2)), feats[1]], ["rbf", "rbf"], ["a", "b"], n, w)



@pytest.mark.parametrize("threads", [1, None])
def test_stage1_in_the_background_is_the_one_call_on_a_copy_of_its_inputs(threads):
    from unioma import _unioma

    x, _ = random_batch(6)
    feats = [xi.numpy().copy() for xi in x]
    n, w = feats[0].shape[0], [0.4, 0.6]
    want = _unioma.input_consensus(feats, ["rbf", "tck"], ["a", "b"], n, w, True, 5, 1000, threads)
    pending = _unioma.input_consensus_start(feats, ["rbf", "tck"], ["a", "b"], n, w, True, 5, 1000, threads)
    kept = feats[0].copy()
    feats[0][:] = 0.0  # copied at the start: changing them now changes nothing
    np.testing.assert_array_equal(pending.result(), want)
    feats[0] = kept
    assert pending.done()
    with pytest.raises(RuntimeError, match="already read"):
        pending.result()
    # Options are refused at the start, inputs when the result is read, with the messages of
    # the one call.
    with pytest.raises(ValueError, match="unknown input kernel 'gauss'"):
        _unioma.input_consensus_start(feats, ["rbf", "gauss"], ["a", "b"], n, w)
    bad = feats[1].copy()
    bad[0, 0] = np.nan
    pending = _unioma.input_consensus_start([feats[0], bad], ["rbf", "rbf"], ["a", "b"], n, w, threads=threads)
    with pytest.raises(ValueError, match="inputs of 'b' hold NaN or infinite values"):
        pending.result()
    # Many at once, read in any order.
    starts = [_unioma.input_consensus_start([f * (1 + k) for f in feats], ["rbf", "rbf"], ["a", "b"], n, w, threads=threads) for k in range(4)]
    for k in (3, 0, 2, 1):
        np.testing.assert_array_equal(
            starts[k].result(), _unioma.input_consensus([f * (1 + k) for f in feats], ["rbf", "rbf"], ["a", "b"], n, w, threads=threads)
        )

@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed is not built")
@pytest.mark.parametrize("couplings", ["pairing", "solved"])
def test_two_gloo_processes_give_the_one_process_loss_and_gradients(tmp_path, couplings):
    script = pathlib.Path(__file__).with_name("ddp_parity.py")
    r = subprocess.run(
        [sys.executable, str(script), str(tmp_path), couplings],
        capture_output=True, text=True, timeout=600,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    one = torch.load(tmp_path / "world1_rank0.pt")
    for rank in range(2):
        two = torch.load(tmp_path / f"world2_rank{rank}.pt")
        for key in one:
            a, b = one[key], two[key]
            err = float((a - b).abs().max()) / max(float(a.abs().max()), 1e-300)
            assert err <= 1e-6, f"rank {rank} {key}: relative error {err:.3e}"


@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed is not built")
def test_ranks_with_different_batch_sizes_are_refused_on_every_rank(tmp_path):
    script = pathlib.Path(__file__).with_name("ddp_parity.py")
    r = subprocess.run([sys.executable, str(script), str(tmp_path), "mismatch"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    for rank in range(2):
        message = (tmp_path / f"mismatch_rank{rank}.txt").read_text()
        assert "different shapes" in message and "same number of samples" in message, message


@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed is not built")
def test_the_example_trains_end_to_end_in_two_processes():
    example = pathlib.Path(__file__).resolve().parents[1] / "examples" / "train_uniOMA.py"
    data = pathlib.Path(__file__).resolve().parent / "fixtures" / "gap-small"
    r = subprocess.run(
        [sys.executable, str(example), "--data", str(data), "--batch", "16", "--epochs", "2",
         "--ddp", "2", "--seeds", "0,1", "--json"],
        capture_output=True, text=True, timeout=600,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    runs = [json.loads(line) for line in r.stdout.splitlines()]
    assert [x["seed"] for x in runs] == [0, 1]
    for x in runs:
        assert x["world"] == 2 and x["steps"] == 2 * (84 // 16)
        assert 0 <= x["cluster_probe"] <= 100
        assert abs(sum(x["lambda"].values()) - 1) < 1e-9 and set(x["lambda"]) == {"clustered", "plain_1", "plain_2", "noise"}
