"""Atomic save/load of tensors (safetensors) with JSON metadata; never unpickles.

Weights ship as `NAME.safetensors` + `NAME.json` (config, data seeds, steps, wall-clock, metrics, git revision).
Checkpoints hold network and optimiser tensors in one safetensors file and counters in its JSON sidecar.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch is imported where tensors are made: the registry and the CLI stay light without it
    import torch


log = logging.getLogger(__name__)


class WeightsError(RuntimeError):
    """A weights or checkpoint file is missing, corrupt or of the wrong kind."""


def atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def read_json(path: str | Path, remedy: str) -> Any:
    """A JSON state file (settings, manifest, sidecar), or ValueError naming it and `remedy` (what to do)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path} is not valid JSON ({error}); {remedy}") from None


def file_digest(path: str | Path) -> str:
    """sha256 of what a weights file computes: its tensors' names, dtypes, shapes and bytes, not its header's
    metadata, so a re-export of the same network compares equal and one retrained at the same path does not."""
    import hashlib

    import torch
    from safetensors import SafetensorError, safe_open

    digest = hashlib.sha256()
    try:
        with safe_open(str(path), "pt") as handle:
            for key in sorted(handle.keys()):
                tensor = handle.get_tensor(key).contiguous()
                digest.update(f"{key}:{tensor.dtype}:{tuple(tensor.shape)};".encode())
                digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    except (SafetensorError, OSError, ValueError) as error:  # read before the weights are loaded: name the file
        raise WeightsError(f"weights file {path} is missing, corrupt or not a safetensors file ({error})") from error
    return digest.hexdigest()


def weights_digests(paths: dict[str, str | None]) -> dict[str, str]:
    """{role: sha256} of the weights files named (None: that role reads no weights)."""
    return {role: file_digest(path) for role, path in paths.items() if path is not None}


WEIGHTS_ROLES = ("depth", "policy", "collision")
"""The networks a flight reads, as the `{role}_weights` settings and `weights_sha256` digests name them."""


def differing_weights(saved: dict[str, str] | None, current: dict[str, str],
                      roles: tuple[str, ...] = WEIGHTS_ROLES) -> list[str]:
    """The roles whose weights differ in content between two records' digests (a role that only one of them
    read differs too), whatever their paths: a resume compares networks, so the same files in another checkout
    resume. [] for a record from before digests were kept (its paths are compared instead)."""
    if saved is None:
        return []
    return [role for role in roles if saved.get(role) != current.get(role)]


def changed_settings(saved: dict[str, Any], current: dict[str, Any], may_change: tuple[str, ...] = (),
                     defaults: dict[str, Any] | None = None) -> list[str]:
    """The settings a resumed run would change: keys of both configs, other than `may_change`, whose values differ
    (compared as JSON, so a tuple equals the list a checkpoint stored). A key of `defaults` that `saved` lacks (a
    setting newer than the checkpoint) counts as trained at its default; `saved` is not modified."""
    saved = {**json.loads(json.dumps(defaults or {})), **saved}
    current = json.loads(json.dumps(current))
    return sorted(k for k in saved.keys() & current.keys() if k not in may_change and saved[k] != current[k])


PAIR_KEY = "file_pair_id"
"""Written into a tensors file's header and its sidecar: the same id says they were written together."""


def save_tensors(path: str | Path, tensors: dict[str, torch.Tensor], sidecar: dict[str, Any] | None = None) -> Path:
    """Write `tensors` to `path` (.safetensors) and, if given, `sidecar` to the .json beside it, atomically."""
    import hashlib

    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    # The two files are replaced one after the other; a kill between them would pair a sidecar with tensors it
    # does not describe. Both carry the same id (the sidecar's own hash: the same pair written again is the same
    # bytes), and `load_tensors` warns when they differ.
    pair = hashlib.sha256(json.dumps(sidecar, sort_keys=True, default=str).encode()).hexdigest()[:16]
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp), metadata={PAIR_KEY: pair})
    os.chmod(tmp, 0o644)  # safetensors creates the file owner-only; shipped weights must be readable
    if sidecar is not None:
        atomic_write_text(path.with_suffix(".json"), json.dumps({**sidecar, PAIR_KEY: pair}, indent=2, sort_keys=True))
    os.replace(tmp, path)
    return path


def load_tensors(path: str | Path, how_to_make: str) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Tensors and sidecar (empty dict if none) of `path`; WeightsError naming the file and `how_to_make`."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"weights file {path} is missing; make it with `{how_to_make}`")
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as error:
        raise WeightsError(f"weights file {path} is corrupt or not a safetensors file ({error}); "
                           f"remake it with `{how_to_make}`") from error
    sidecar_path = path.with_suffix(".json")
    sidecar: dict[str, Any] = {}
    if sidecar_path.is_file():
        try:
            sidecar = json.loads(sidecar_path.read_text())
        except json.JSONDecodeError as error:
            raise WeightsError(f"sidecar {sidecar_path} is not valid JSON ({error}); "
                               f"remake it with `{how_to_make}`") from error
        if PAIR_KEY in sidecar:  # files written before the id have none: nothing to compare
            from safetensors import safe_open

            with safe_open(str(path), "pt") as handle:
                pair = (handle.metadata() or {}).get(PAIR_KEY)
            if pair is not None and pair != sidecar[PAIR_KEY]:
                # told, not refused: refusing would strand a checkpoint whose run can still resume
                log.warning("%s and its sidecar %s were not written together (a kill between the two writes?): "
                            "the sidecar may describe other tensors; `%s` remakes both", path, sidecar_path.name,
                            how_to_make)
    return tensors, sidecar


def optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Flatten an optimiser's state into tensors (state) and JSON (param groups)."""
    import torch

    state = optimizer.state_dict()
    tensors = {}
    for index, entry in state["state"].items():
        for key, value in entry.items():
            tensors[f"optim.{index}.{key}"] = value if torch.is_tensor(value) else torch.tensor(value)
    return tensors, {"param_groups": state["param_groups"]}


def restore_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        if not name.startswith("optim."):
            continue
        _, index, key = name.split(".", 2)
        state.setdefault(int(index), {})[key] = value
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def git_revision() -> str:
    """This checkout's short git revision ("-dirty" with uncommitted edits); where git cannot say (a tree
    without `.git`: a `git archive` of a commit, to pin long runs to it) the commit named in
    `MONOAVOID_GIT_REVISION`, else "unknown". A real checkout's own answer always wins over the variable."""
    found = _git_revision()
    declared = os.environ.get("MONOAVOID_GIT_REVISION", "").strip()
    if found != "unknown" or not declared:
        if declared and declared != found:
            log.warning("MONOAVOID_GIT_REVISION=%s ignored: this checkout is at %s", declared, found)
        return found
    return declared


def _git_revision() -> str:
    try:
        root = Path(__file__).resolve().parents[2]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             timeout=5)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
        return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "") if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"
