"""What a training run is (its settings and digest), and its files: checkpoints, the kept policy, a warm start.

A run's *settings* are everything that determines it (:func:`run_settings`); their digest keys its
checkpoint, so a run resumes only from a checkpoint of the same settings, and a rerun of a finished
run resumes its last checkpoint and trains nothing. The files' layout is the training contract
(:mod:`common.contracts.training`). Checkpoints hold only tensors and plain values and load with
``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch

from common.errors import UserError

#: ``policy.pt``'s format (see :mod:`common.contracts.training`).
POLICY_FORMAT = 2  # 2: the settings name the architecture


def scenario_digest(scenario) -> str:
    """Fingerprint of the demand and network a policy is trained on (lambda_ij, t_ij, d_ij; with time
    bins also each bin's lambda_ij(b) and the bins)."""
    h = hashlib.sha256()
    for a in (scenario.lam, scenario.tt, scenario.dist):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    if scenario.n_bins > 1:
        h.update(np.ascontiguousarray(scenario.bin_lam, dtype=np.float64).tobytes())
        h.update(np.array(scenario.bins, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def run_settings(scenario, spec, config, seed: int, init: dict | None = None) -> tuple[dict, str]:
    """Everything that determines a training run, and its digest.

    With time bins the settings also record the bins and the observation size the policy is
    trained on (:mod:`sim.policies.ppo` refuses a model whose observation differs). A warm-started
    run also records its starting policy (:func:`load_init`).
    """
    settings = {"config": config.record(), "spec": spec.kwargs(), "seed": seed, "fleet": scenario.fleet,
                "zones": list(scenario.zone_ids), "scenario": scenario_digest(scenario)}
    if init is not None:
        settings["init"] = init
    if scenario.n_bins > 1:
        from sim.env import TIME_FEATURES

        settings["bins"] = [[int(a), int(b)] for a, b in scenario.bins]
        settings["obs_dim"] = scenario.n * (3 + spec.obs_due_intervals) + TIME_FEATURES
    return settings, settings_digest(settings)


def settings_digest(settings: dict) -> str:
    """The digest of a run's settings (what ``config.json`` records)."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def save(path: Path, obj: dict) -> None:
    """Write a checkpoint or policy file whole: a temporary sibling, then a rename."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def load(path: Path) -> dict:
    """A policy or checkpoint file; a truncated or foreign file is one line naming it."""
    import pickle
    import zipfile

    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    # torch.load is a parser: on bytes that are not a torch file it fails in many ways (zip errors, an
    # unpickler's IndexError or KeyError on a random stream), and every one of them means the file is unreadable.
    except (RuntimeError, EOFError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile, OSError, IndexError,
            KeyError, TypeError, AttributeError, OverflowError, MemoryError) as exc:
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        raise UserError(f"{path}: not a readable policy or checkpoint file ({reason}); delete it and rerun the "
                        "stage that writes it") from None
    if not isinstance(blob, dict):
        raise UserError(f"{path}: not a policy or checkpoint file (expected a dictionary of tensors, found "
                        f"{type(blob).__name__})")
    return blob


def weights_fingerprint(blob: dict) -> str:
    """A fingerprint of a policy file's weights and observation normaliser."""
    h = hashlib.sha256()
    for part in (blob["agent"], blob["obs_rms"]):
        for key in sorted(part):
            value = part[key]
            h.update(key.encode())
            h.update(value.numpy().tobytes() if torch.is_tensor(value) else repr(value).encode())
    return h.hexdigest()[:16]


def load_init(path: Path, scenario) -> tuple[dict, dict]:
    """A trained ``policy.pt`` to start from, and what the run's settings record of it: the
    iteration it was kept at and a fingerprint of its weights and observation normaliser (so a
    retrained starting policy restarts the runs warm-started from it)."""
    if not path.exists():
        raise UserError(f"{path}: no trained PPO policy to warm-start from (run the train stage first)")
    blob = load(path)
    zones = json.loads(blob["settings"])["zones"]
    if list(zones) != list(scenario.zone_ids):
        raise UserError(f"{path}: trained on zones {zones}, not this scenario's {list(scenario.zone_ids)}")
    return blob, {"iteration": int(blob["iteration"]), "weights": weights_fingerprint(blob)}


def policy_blob(digest: str, settings: dict, agent, obs_rms, iteration: int, validation: dict) -> dict:
    """The contents of ``policy.pt`` (:mod:`common.contracts.training`)."""
    return {"format": POLICY_FORMAT, "digest": digest, "settings": json.dumps(settings), "agent": agent.state_dict(),
            "obs_dim": agent.obs_dim, "obs_rms": obs_rms.state() if obs_rms else {}, "iteration": iteration,
            "validation": json.dumps(validation)}
