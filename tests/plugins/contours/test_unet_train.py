"""probscap train: learning, determinism, early stopping, resume from checkpoints (also after kill -9)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from _contour_dataset import write_dataset  # noqa: E402

from probscap.errors import InputError  # noqa: E402
from probscap.plugins.contours.unet.train import TrainSettings, dice_scores, train  # noqa: E402

# the mechanics; randomisation: test_randomize.py
TINY = dict(depth=2, base_width=8, input_size=32, batch_size=4, lr=3e-3, randomize=False)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("data"), n=16, size=32, seed=0, clutter=False)


def quiet(_line):
    pass


def run(settings, out, **kw):
    return train(settings, out, device="cpu", threads=1, progress=False, log=quiet, **kw)


def checkpoint_state(out):
    return torch.load(out / "checkpoint.pt", weights_only=True)


def test_dice_scores():
    a = np.zeros((2, 4, 4))
    a[0, :2] = 1.0  # 8 px
    b = np.zeros((2, 4, 4))
    b[0, 1:3] = 1.0  # 8 px, 4 shared
    assert np.allclose(dice_scores(a, b), [2 * 4 / 16, 1.0])


def test_a_tiny_training_run_reduces_the_loss_and_learns(data, tmp_path):
    summary = run(TrainSettings(task="segment", data=str(data), epochs=10, patience=10, **TINY), tmp_path)
    hist = json.loads((tmp_path / "history.json").read_text())["history"]
    assert len(hist) == 10 and summary["epochs_run"] == 10
    assert hist[-1]["train_loss"] < 0.6 * hist[0]["train_loss"]
    assert summary["best_dice"] > 0.85
    assert all(h["seconds"] > 0 and h["peak_memory_mb"] > 0 for h in hist)
    assert (tmp_path / "model.pt").exists() and not list(tmp_path.glob("*.tmp*"))


def test_same_seed_same_weights_and_resume_equals_an_uninterrupted_run(data, tmp_path):
    s4 = TrainSettings(task="segment", data=str(data), epochs=4, patience=10, **TINY)
    run(s4, tmp_path / "a")
    run(TrainSettings(task="segment", data=str(data), epochs=2, patience=10, **TINY), tmp_path / "b")
    summary = run(s4, tmp_path / "b")  # epochs may grow on resume
    assert summary["resumed_from"] == 2 and summary["epochs_run"] == 4
    a, b = checkpoint_state(tmp_path / "a"), checkpoint_state(tmp_path / "b")
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert [h["val_dice"] for h in a["history"]] == [h["val_dice"] for h in b["history"]]


def test_other_settings_do_not_resume_silently(data, tmp_path):
    run(TrainSettings(task="segment", data=str(data), epochs=1, **TINY), tmp_path)
    other = TrainSettings(task="segment", data=str(data), epochs=2, **{**TINY, "lr": 1e-3})
    with pytest.raises(InputError, match="lr = 0.003 there, 0.001 now"):
        run(other, tmp_path)
    assert run(other, tmp_path, restart=True)["resumed_from"] is None


def test_early_stopping_and_a_finished_run(data, tmp_path):
    s = TrainSettings(task="segment", data=str(data), epochs=20, patience=2, **{**TINY, "lr": 1e-12})
    summary = run(s, tmp_path)
    assert summary["epochs_run"] == 3 and summary["stopped"].startswith("early stop")
    lines = []
    again = train(s, tmp_path, device="cpu", threads=1, progress=False, log=lines.append)
    assert again["epochs_run"] == 3 and "already finished" in lines[0]


def test_cross_view_task_trains(data, tmp_path):
    summary = run(TrainSettings(task="ap2lat", data=str(data), epochs=2, **TINY), tmp_path)
    assert summary["epochs_run"] == 2
    from probscap.plugins.contours.unet.model import load_weights

    spec, _, meta = load_weights(tmp_path / "model.pt")
    assert spec.task == "ap2lat" and meta["training"]["task"] == "ap2lat"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"task": "lat2lat"}, "--task"),
        ({"epochs": 0}, "--epochs"),
        ({"input_size": 30}, "multiple"),
        ({"loss": "l2"}, "--loss"),
    ],
)
def test_bad_settings(data, kwargs, match):
    with pytest.raises(InputError, match=match):
        TrainSettings(**{"task": "segment", "data": str(data), **kwargs})


def test_cli_errors_are_one_line(tmp_path, capsys):
    from probscap.cli import main

    code = main(["train", "--task", "segment", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("probscap: error: ") and "no such data set directory" in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_kill_9_then_rerun_resumes_from_the_last_checkpoint(tmp_path):
    data = write_dataset(tmp_path / "data", n=24, size=64, seed=1, clutter=False)
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "probscap.cli",
        "train",
        "--task",
        "segment",
        "--data",
        str(data),
        "--out",
        str(out),
        "--epochs",
        "8",
        "--patience",
        "8",
        "--depth",
        "2",
        "--base-width",
        "8",
        "--input-size",
        "64",
        "--batch-size",
        "4",
        "--lr",
        "3e-3",
        "--threads",
        "1",
        "--device",
        "cpu",
        "--quiet",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    try:
        while time.time() < deadline:
            hist = out / "history.json"
            if hist.exists() and len(json.loads(hist.read_text())["history"]) >= 2:
                break
            if proc.poll() is not None:
                pytest.fail(f"training ended before it could be killed: {proc.communicate()}")
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    killed_at = len(json.loads((out / "history.json").read_text())["history"])
    assert 2 <= killed_at < 8, "the run was not killed mid-way"
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"from the checkpoint of epoch {killed_at}" in res.stdout
    hist = json.loads((out / "history.json").read_text())["history"]
    assert [h["epoch"] for h in hist] == list(range(1, 9))
    assert not list(out.glob(".*.tmp*"))
    # the same run without the kill ends with the same weights
    ref = tmp_path / "ref"
    settings = TrainSettings(
        task="segment",
        data=str(data),
        epochs=8,
        patience=8,
        depth=2,
        base_width=8,
        input_size=64,
        batch_size=4,
        lr=3e-3,
    )
    run(settings, ref)
    a, b = checkpoint_state(out), checkpoint_state(ref)
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k


def test_a_view_the_data_lacks_is_named_once(data, tmp_path):
    """``train --views AP,XX`` said "needs views XX and XX"."""
    settings = TrainSettings(task="segment", data=str(data), views=("AP", "XX"), epochs=1, **TINY)
    with pytest.raises(
        InputError,
        match=r"the segment task needs view XX, but the sample has no XX "
        r"\(it has AP, LAT\); choose --views among those",
    ):
        run(settings, tmp_path / "o")


def test_domain_randomised_training_with_a_local_contrast_channel_learns(tmp_path):
    # the randomisation changes every batch (window, gamma, occluders, collimator, noise, ...): a harder task, still
    # learnt
    data = write_dataset(tmp_path / "data", n=24, size=32, seed=1, clutter=True)
    s = TrainSettings(
        task="segment", data=str(data), epochs=12, patience=12, **{**TINY, "randomize": True, "local_contrast": True}
    )
    summary = run(s, tmp_path / "out")
    assert summary["best_dice"] > 0.7
    from probscap.plugins.contours.unet.model import load_weights

    spec, _, meta = load_weights(tmp_path / "out" / "model.pt")
    assert spec.local_contrast and meta["training"]["randomize"] is True


# fine-tuning (--init) and data set weights (--data-weights)


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    """A tiny trained segment model to fine-tune from."""
    out = tmp_path_factory.mktemp("trained")
    run(TrainSettings(task="segment", data=str(data), epochs=2, patience=10, **TINY), out)
    return out / "model.pt"


def test_fine_tuning_starts_from_the_init_weights_exactly(data, trained, tmp_path):
    import hashlib

    from probscap.plugins.contours.unet.model import load_weights
    from probscap.plugins.contours.unet.train import initial_model

    stored = torch.load(trained, weights_only=True)["state_dict"]
    arch = {k: v for k, v in TINY.items() if k not in ("depth", "base_width", "input_size")}
    settings = TrainSettings(task="segment", data=str(data), init=str(trained), epochs=1, **{**arch, "lr": 1e-30})
    assert (settings.depth, settings.base_width, settings.input_size) == (2, 8, 32)  # the file's, not the defaults
    model, digest = initial_model(settings)
    assert digest == hashlib.sha256(trained.read_bytes()).hexdigest()
    for k, v in model.state_dict().items():
        assert torch.equal(v, stored[k]), k
    # through the training loop: Adam steps of ~1e-30 leave float32 parameters of |w| > 2e-23 unchanged, so after an
    # epoch (no batch norm: nothing else moves) the network is still the init file's, bit for bit
    run(settings, tmp_path)
    after = checkpoint_state(tmp_path)
    for k, v in after["model"].items():
        assert torch.equal(v, stored[k]), k
    assert after["init_sha256"] == digest
    assert load_weights(tmp_path / "model.pt")[2]["training"]["init_sha256"] == digest
    # and it predicts as well as the run it came from did on the same validation images; that start is epoch 0, the
    # best so far, and an epoch that does not beat it leaves model.pt the init weights
    first = json.loads((trained.parent / "history.json").read_text())["history"]
    best = max(h["val_dice"] for h in first)
    record = json.loads((tmp_path / "history.json").read_text())
    assert record["init_val_dice"] == pytest.approx(best)
    assert record["history"][0]["val_dice"] == pytest.approx(best)
    spec, model_pt, meta = load_weights(tmp_path / "model.pt")
    assert meta["metrics"]["epoch"] == 0 and after["best_epoch"] == 0
    for k, v in model_pt.state_dict().items():
        assert torch.equal(v, stored[k]), k


def test_an_architecture_or_task_that_contradicts_the_init_file_is_refused(data, trained):
    with pytest.raises(InputError, match=r"--base-width 16 \(the file: 8\).*contradict"):
        TrainSettings(task="segment", data=str(data), init=str(trained), base_width=16)
    with pytest.raises(InputError, match=r"--batch-norm True \(the file: False\)"):
        TrainSettings(task="segment", data=str(data), init=str(trained), batch_norm=True)
    with pytest.raises(InputError, match="holds segment weights, not ap2lat; pass --task segment"):
        TrainSettings(task="ap2lat", data=str(data), init=str(trained))
    with pytest.raises(InputError, match="does not exist"):
        TrainSettings(task="segment", data=str(data), init=str(trained.parent / "none.pt"))


def test_a_fine_tune_may_change_the_input_size_and_keeps_the_parameters(data, trained, tmp_path):
    from probscap.plugins.contours.unet.model import load_weights
    from probscap.plugins.contours.unet.train import initial_model

    arch = {k: v for k, v in TINY.items() if k not in ("depth", "base_width", "input_size")}
    settings = TrainSettings(task="segment", data=str(data), init=str(trained), input_size=48, epochs=1, **arch)
    assert (settings.depth, settings.base_width, settings.input_size) == (2, 8, 48)  # the size asked, the file's net
    stored = torch.load(trained, weights_only=True)["state_dict"]
    model, _ = initial_model(settings)
    for k, v in model.state_dict().items():
        assert torch.equal(v, stored[k]), k
    run(settings, tmp_path)
    spec = load_weights(tmp_path / "model.pt")[0]
    assert spec.input_size == 48  # the plugin then feeds it 48 px inputs
    with pytest.raises(InputError, match="multiple"):
        TrainSettings(task="segment", data=str(data), init=str(trained), input_size=30)


def test_init_shipped_takes_the_packaged_architecture(data):
    from probscap.plugins.contours.unet.model import load_weights
    from probscap.plugins.contours.unet.plugin import shipped_weights

    spec = load_weights(shipped_weights("segment"))[0]
    s = TrainSettings(task="segment", data=str(data), init="shipped")
    assert s.init_path() == shipped_weights("segment")
    assert s.spec() == spec


def _within_binomial(count, n, p, sds=4.0):
    return abs(count - n * p) <= sds * np.sqrt(n * p * (1 - p))


def test_epoch_order_draws_the_sets_by_their_weights():
    from probscap.plugins.contours.unet.train import epoch_order

    sets = np.repeat([0, 1, 2], [60, 30, 10])
    weights = (1.0, 3.0, 1.0)
    p = np.array([60, 90, 10]) / 160.0
    rng = np.random.default_rng(7)
    counts = np.zeros(3, dtype=int)
    for _ in range(50):
        order = epoch_order(sets, weights, rng)
        assert len(order) == 100 and order.min() >= 0 and order.max() < 100
        drawn = np.bincount(sets[order], minlength=3)
        counts += drawn
        # within a set no image repeats before all of the set were drawn
        for k in range(3):
            picked = order[sets[order] == k]
            n_k = int(np.sum(sets == k))
            assert np.bincount(picked, minlength=100).max() <= -(-len(picked) // n_k)
    for k in range(3):
        assert _within_binomial(counts[k], 5000, p[k]), (k, counts)
    again = [epoch_order(sets, weights, np.random.default_rng(3)) for _ in range(2)]
    assert np.array_equal(*again)  # seeded


def test_a_weighted_training_run_follows_the_weights_and_scores_each_set(tmp_path):
    a = write_dataset(tmp_path / "a", n=16, size=32, seed=2, clutter=False)
    b = write_dataset(tmp_path / "b", n=16, size=32, seed=3, clutter=True)
    s = TrainSettings(task="segment", data=(str(a), str(b)), data_weights=(1, 3), epochs=3, patience=10, **TINY)
    run(s, tmp_path / "out")
    hist = json.loads((tmp_path / "out" / "history.json").read_text())["history"]
    n_train = np.array(hist[0]["train_images_by_set"]).sum()
    assert n_train == 2 * (32 - round(0.2 * 32))  # the epoch is as long as the training split
    # the split decides how many training images each set has: 26 samples of two views
    drawn = np.sum([h["train_images_by_set"] for h in hist], axis=0)
    n_val = np.array(hist[0]["val_images_by_set"])
    n_k = 2 * np.array([16, 16]) - n_val
    p_b = 3 * n_k[1] / (n_k[0] + 3 * n_k[1])
    assert _within_binomial(drawn[1], drawn.sum(), p_b), drawn
    for h in hist:
        d = np.array(h["val_dice_by_set"])
        w = np.array([1.0, 3.0]) * n_val
        assert h["val_dice"] == pytest.approx(float(np.sum(w * d) / np.sum(w)), rel=1e-12)


@pytest.mark.parametrize(
    "weights, match",
    [((1.0,), "gives 1 weight"), ((1.0, 0.0), "must all be > 0"), ((1.0, -2.0), "must all be > 0")],
)
def test_bad_data_weights(data, weights, match):
    with pytest.raises(InputError, match=match):
        TrainSettings(task="segment", data=(str(data), str(data)), data_weights=weights)


def test_cli_init_contradiction_and_bad_weights_are_one_line_errors(data, trained, tmp_path, capsys):
    from probscap.cli import main

    base = ["train", "--task", "segment", "--data", str(data), "--out", str(tmp_path / "o"), "--init", str(trained)]
    assert main([*base, "--base-width", "16"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--base-width 16 (the file: 8)" in err and len(err.splitlines()) == 1
    assert main([*base, "--data-weights", "1,x"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--data-weights takes comma-separated numbers" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_cli_fine_tunes_with_weights(data, trained, tmp_path, capsys):
    from probscap.cli import main

    out = tmp_path / "ft"
    args = ["train", "--task", "segment", "--data", str(data), str(data), "--out", str(out), "--init", str(trained)]
    args += ["--data-weights", "1,2", "--epochs", "1", "--batch-size", "4", "--no-randomize", "--threads", "1"]
    assert main([*args, "--device", "cpu", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "epoch 0 (the --init weights)" in text and "data weights [1.0, 2.0]" in text and "; by set " in text
    record = json.loads((out / "history.json").read_text())
    assert record["settings"]["init"] == str(trained) and record["settings"]["data_weights"] == [1.0, 2.0]
    assert record["spec"]["base_width"] == 8 and record["spec"]["input_size"] == 32  # the file's, not the defaults
