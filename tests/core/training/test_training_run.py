"""Training end to end on real DemoGen data: overfitting, checkpoints, exact resume, progress, bench."""

from __future__ import annotations

import copy
import json
import time
from pathlib import Path

import pytest
import torch
from dockanywhere.core.policies.dp3 import DP3Policy
from dockanywhere.core.policies.dp3.configuration import CPU_OVERRIDES
from dockanywhere.core.training import bench_training, latest_checkpoint, load_contract_arrays, load_policy, train
from dockanywhere.core.training.evaluate import open_loop_errors
from dockanywhere.core.training.scalars import SCALAR_TAGS, TAG_LOSS, TAG_LR, TAG_SAMPLES_PER_S, TENSORBOARD_DIR
from safetensors.torch import load_file
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

torch.set_num_threads(1)

DEMOGEN = Path(__file__).resolve().parents[3] / "data" / "demogen"
SPECS = Path(__file__).resolve().parents[2] / "data" / "demogen"
MUG, MUG_SPEC = DEMOGEN / "mug.zarr", SPECS / "mug.yaml"

TINY = dict(
    down_dims=[16, 32],
    diffusion_step_embed_dim=16,
    pointnet_channels=[16, 32, 64],
    encoder_output_dim=32,
    state_mlp_dims=[32, 32],
    lr_warmup_steps=2,
)


def _run_kwargs(**extra):
    kw = dict(
        preset="simple_dp3",
        epochs=4,
        batch_size=16,
        device="cpu",
        seed=3,
        describe=MUG_SPEC,
        progress=False,
        episodes=[0, 1],
        num_points=64,
        val_ratio=0.5,
        checkpoint_every=2,
        config_overrides=TINY,
    )
    return {**kw, **extra}


class Interrupt(Exception):
    pass


def scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of a run's event files, read back with TensorBoard's own reader: tag -> (step, value)."""
    acc = EventAccumulator(str(run_dir / TENSORBOARD_DIR))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A tiny run trained for 4 epochs without interruption (checkpoints at epochs 2 and 4)."""
    out = tmp_path_factory.mktemp("full")
    events = []
    result = train(MUG, out, on_progress=lambda f, s: events.append((f, s)), **_run_kwargs())
    return out, result, events


def test_run_directory_contents(finished_run):
    out, result, events = finished_run
    assert result.epochs == 4 and result.global_step > 0 and result.final_val_loss is not None
    ckpts = sorted(p.name for p in (out / "checkpoints").iterdir() if p.is_dir())
    assert ckpts == ["epoch_000002", "epoch_000004"] and latest_checkpoint(out).name == "epoch_000004"
    files = {p.suffix for p in out.rglob("*") if p.is_file() and TENSORBOARD_DIR not in p.relative_to(out).parts}
    assert files <= {".json", ".safetensors", ".png"}  # no pickle anywhere (event files are protobuf records)
    assert (out / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "done" and run["checkpoint"] == "checkpoints/epoch_000004"
    assert run["metadata"]["training"]["samples_per_s"] > 0
    assert run["metadata"]["dataset"]["attrs"]["action"]["mode"] == "absolute"
    fractions = [f for f, _ in events]
    assert events[0] == (0.0, "load") and events[-1] == (1.0, "done")
    assert fractions == sorted(fractions) and [s for _, s in events].count("checkpoint") == 2


def test_tensorboard_scalars_beside_the_checkpoints(finished_run):
    out, result, _ = finished_run
    assert result.tensorboard_dir == out / TENSORBOARD_DIR and (out / "checkpoints").is_dir()
    assert [p.name.startswith("events.out.tfevents.") for p in result.tensorboard_dir.iterdir()] == [True]
    got = scalars(out)
    assert set(got) == set(SCALAR_TAGS)
    steps = [s for s, _ in got[TAG_LOSS]]
    assert steps == sorted(set(steps)) and steps[-1] == result.global_step
    assert [s for s, _ in got[TAG_LR]] == steps and all(v > 0 for _, v in got[TAG_SAMPLES_PER_S])
    assert [s for s, _ in got["epoch/train_loss"]][-1] == result.global_step and len(got["epoch/val_loss"]) == 4
    assert got["epoch/train_loss"][-1][1] == pytest.approx(result.final_train_loss, rel=1e-6)
    warm_up = TINY["lr_warmup_steps"]
    assert got[TAG_LR][0][1] < got[TAG_LR][warm_up][1]  # cosine warm-up, then decay
    assert json.loads((out / "run.json").read_text())["tensorboard"] == TENSORBOARD_DIR


def test_loaded_checkpoint_gives_identical_actions(finished_run):
    out, _, _ = finished_run
    arrays = load_contract_arrays(MUG, MUG_SPEC, episodes=[0], num_points=64, seed=3)
    obs = {
        "point_cloud": torch.from_numpy(arrays.point_cloud[None, :2]),
        "agent_pos": torch.from_numpy(arrays.state[None, :2]),
    }

    def act(policy):
        return policy.predict_action(obs, generator=torch.Generator().manual_seed(0))["action"]

    a = act(load_policy(out))
    b = act(load_policy(out / "checkpoints" / "epoch_000004"))
    assert a.shape == (1, 8, 7) and torch.equal(a, b)
    assert not torch.equal(a, act(load_policy(out, use_ema=False)))  # EMA weights are the default


def test_resume_continues_from_saved_step_and_matches_uninterrupted(finished_run, tmp_path):
    full_dir, full, _ = finished_run

    stages = []

    def stop_after_first_checkpoint(fraction, stage):  # mid-epoch, with steps logged past the checkpoint
        stages.append(stage)
        if stage == "train" and "checkpoint" in stages:
            raise Interrupt

    with pytest.raises(Interrupt):
        train(MUG, tmp_path, on_progress=stop_after_first_checkpoint, **_run_kwargs())
    saved = json.loads((latest_checkpoint(tmp_path) / "train_state.json").read_text())
    assert saved["epoch"] == 2 and saved["global_step"] == full.global_step // 2

    with pytest.raises(ValueError, match="resume=True"):
        train(MUG, tmp_path, **_run_kwargs())
    with pytest.raises(ValueError, match="batch_size"):
        train(MUG, tmp_path, resume=True, **_run_kwargs(batch_size=8))

    events = []
    resumed = train(MUG, tmp_path, resume=True, on_progress=lambda f, s: events.append((f, s)), **_run_kwargs())
    train_fracs = [f for f, s in events if s == "train"]
    assert train_fracs and min(train_fracs) > 0.5  # no step before the checkpoint was redone
    assert resumed.global_step == full.global_step
    # same weights, EMA, normaliser, AdamW moments and loss history as the uninterrupted run (CPU, 1 thread)
    for name in ("policy.safetensors", "train_state.safetensors"):
        a = load_file(str(full_dir / "checkpoints" / "epoch_000004" / name))
        b = load_file(str(tmp_path / "checkpoints" / "epoch_000004" / name))
        assert a.keys() == b.keys()
        diff = [k for k in a if not torch.equal(a[k], b[k])]
        assert not diff, diff[:5]
    sa = json.loads((full_dir / "checkpoints" / "epoch_000004" / "train_state.json").read_text())
    sb = json.loads((tmp_path / "checkpoints" / "epoch_000004" / "train_state.json").read_text())
    assert sa["lr_scheduler"] == sb["lr_scheduler"] and sa["ema"] == sb["ema"]
    # the steps logged after the checkpoint by the interrupted process are purged: one curve, the same one
    assert scalars(tmp_path)[TAG_LOSS] == scalars(full_dir)[TAG_LOSS]


def test_tiny_model_overfits_two_real_episodes_under_1cm(tmp_path):
    """2 mug episodes (63 frames each, 128 points): open-loop position error of the EMA policy < 1 cm."""
    t0 = time.perf_counter()
    overrides = CPU_OVERRIDES
    result = train(
        MUG,
        tmp_path,
        epochs=100,
        batch_size=32,
        device="cpu",
        seed=0,
        describe=MUG_SPEC,
        progress=False,
        episodes=[0, 1],
        num_points=128,
        checkpoint_every=100,
        config_overrides=overrides,
    )
    policy = load_policy(tmp_path)
    arrays = load_contract_arrays(MUG, MUG_SPEC, episodes=[0, 1], num_points=128, seed=0)
    err = open_loop_errors(policy, arrays)
    print(f"overfit: {result.global_step} steps, {time.perf_counter() - t0:.1f} s, {err}")
    assert err["position_error_mean_m"] < 0.01, err
    # the measurement can fail: the same network untrained (same normaliser) is centimetres off
    untrained = DP3Policy(policy.config, copy.deepcopy(policy.normalizer)).eval()
    assert open_loop_errors(untrained, arrays, stride=4)["position_error_mean_m"] > 0.03


def test_bench_reports_throughput_and_latency():
    synthetic = bench_training("simple_dp3", "cpu", steps=1, batch_size=2, num_points=64, warmup=0, inference_repeats=1)
    assert synthetic["samples_per_s"] > 0 and synthetic["inference_ms_per_chunk"] > 0
    assert synthetic["data"] == "synthetic" and synthetic["num_points"] == 64
    real = bench_training(
        "simple_dp3",
        "cpu",
        steps=1,
        batch_size=2,
        num_points=32,
        warmup=0,
        inference_repeats=1,
        dataset_path=MUG,
        describe=MUG_SPEC,
    )
    assert real["num_points"] == 32 and real["samples_per_s"] > 0
