"""Saving a DP3 policy: safetensors + JSON only, and a loaded policy acts exactly like the saved one."""

from __future__ import annotations

import json

import pytest
import torch
from dockanywhere.core.policies.dp3 import load_policy_dir, read_policy_json, save_policy
from dockanywhere.core.training.optim import make_optimization, train_step
from dp3_helpers import obs_of, random_batch, tiny_policy
from safetensors.torch import load_file

torch.set_num_threads(1)


def _actions(policy, batch, seed=7):
    return policy.predict_action(obs_of(batch), generator=torch.Generator().manual_seed(seed))["action_pred"]


def test_saved_and_loaded_policy_gives_identical_actions(tmp_path):
    batch = random_batch(B=2)
    policy = tiny_policy(batch, lr_warmup_steps=0, optimizer_lr=1e-3)
    optim = make_optimization(policy, total_steps=5)
    for _ in range(3):  # move EMA and raw weights apart
        train_step(policy, batch, optim, generator=torch.Generator().manual_seed(1))
    save_policy(tmp_path, policy, optim.ema.shadow_params, metadata={"note": "test"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.json", "policy.safetensors"]
    doc = json.loads((tmp_path / "policy.json").read_text())
    assert doc["metadata"] == {"note": "test"} and doc["config"]["down_dims"] == [16, 32]
    assert read_policy_json(tmp_path)["format"] == "dockanywhere-dp3"

    tensors = load_file(str(tmp_path / "policy.safetensors"))
    groups = {k.split("/", 1)[0] for k in tensors}
    assert groups == {"model", "ema", "normalizer"}
    assert "normalizer/action_scale" in tensors

    raw = load_policy_dir(tmp_path, use_ema=False)
    policy.eval()
    assert torch.equal(_actions(raw, batch), _actions(policy, batch))

    ema_model = tiny_policy(batch, lr_warmup_steps=0).eval()
    ema_model.load_state_dict(policy.state_dict())
    optim.ema.copy_to(ema_model.parameters())
    ema = load_policy_dir(tmp_path)  # EMA weights by default
    assert torch.equal(_actions(ema, batch), _actions(ema_model, batch))
    assert not torch.equal(_actions(ema, batch), _actions(raw, batch))
    assert not ema.training


def test_load_rejects_a_foreign_directory(tmp_path):
    with pytest.raises(ValueError, match="policy.json"):
        load_policy_dir(tmp_path)
    (tmp_path / "policy.json").write_text(json.dumps({"format": "other", "version": 1}))
    with pytest.raises(ValueError, match="not a dockanywhere-dp3"):
        load_policy_dir(tmp_path)
