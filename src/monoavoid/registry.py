"""The weights registry: every trained network by name, the one place that knows where weights files live.

`list_weights()` names them; `weights_path(name)` finds the file (a registered name or a path to a
`.safetensors` file of the user's own); `load_weights(name)` reads its tensors and sidecar. The pilots, the
predictor and the depth estimator take a name or a path and resolve it here.

Two folders are searched: the package's `weights/` (in the wheel: what the systems fly) and, in a source
checkout, `extras/weights/` beside `src/` (variants only Table 5 and the docs need; `monoavoid reproduce` finds
them there, or re-makes them with the command their sidecar names).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from monoavoid.weights_io import WeightsError, file_digest, load_tensors, read_json

PACKAGE_DIR = Path(str(resources.files("monoavoid") / "weights"))
EXTRAS_DIR = Path(__file__).resolve().parents[2] / "extras" / "weights"

log = logging.getLogger(__name__)

DEFAULT_POLICY = {"estimated": "policy_mix", "true": "policy_true_l20"}
"""The Rainbow policy each depth mode flies by default: on estimated depth the course-family policy (`policy_mix`,
issue 18; the paper-course lambda-40 policy is `policy`, which Tables 3 and 6's paper rows and `monoavoid reproduce`
fly), and the lambda-20 policy trained on true depth."""
DEFAULT_PREDICTOR = {"rl": "collision_rl", "straight": "collision_straight"}
"""The collision predictor guarding each nominal pilot, trained on that pilot's flights."""
DEFAULT_DEPTH = "depth"
DEFAULT_DEPTH_BY_SYSTEM = {"expert-only": "depth_mix"}
"""Systems without the RL pilot whose depth CNN is not DEFAULT_DEPTH unless asked: expert-only flies the course
family's CNN since 2026-12-22, chosen on validation courses over `depth` (docs/safety.md, "expert-only on the
course family"); astar-only, not flown there, keeps `depth`."""
GUARDED_BY = "guarded_by"
"""A policy sidecar's key: {system or "rl": predictor name}, the predictors trained beside that pilot (for the
hybrid named, or for the pilot flying alone)."""
DEPTH_TRAINED_ON = "depth_weights"
"""A predictor sidecar's key: the depth CNN its data was seen through (a registered name, or a path), for the
record: what a system flies on is `systems.depth_weights_for`'s choice, not the predictor's."""

_KINDS = (("collision_", "collision predictor"), ("policy", "rainbow policy"), ("depth", "depth cnn"))


def weights_kind(name: str) -> str:
    """"depth cnn", "rainbow policy" or "collision predictor", from the name's prefix."""
    for prefix, kind in _KINDS:
        if name.startswith(prefix):
            return kind
    return "unknown"


def _folders() -> list[Path]:
    return [folder for folder in (PACKAGE_DIR, EXTRAS_DIR) if folder.is_dir()]


def list_weights(kind: str | None = None) -> list[str]:
    """Registered weights names (sorted), optionally only those of one kind ("depth cnn", "rainbow policy",
    "collision predictor")."""
    kinds = [k for _, k in _KINDS]
    if kind is not None and kind not in kinds:
        raise ValueError(f"unknown weights kind {kind!r}; valid: {', '.join(repr(k) for k in dict.fromkeys(kinds))}")
    names = {path.stem for folder in _folders() for path in folder.glob("*.safetensors")}
    return sorted(name for name in names if kind is None or weights_kind(name) == kind)


def weights_path(name_or_path: str | Path) -> Path:
    """The file of a registered name, or `name_or_path` itself when it names a file; WeightsError otherwise."""
    text = str(name_or_path)
    if text.endswith(".safetensors") or "/" in text or Path(text).is_file():
        return Path(text)
    for folder in _folders():
        candidate = folder / f"{text}.safetensors"
        if candidate.is_file():
            return candidate
    raise WeightsError(f"no weights named {text!r}; registered: {', '.join(list_weights())} "
                       "(or pass a path to a .safetensors file)")


def registered_name(name_or_path: str | Path, sha256: str | None = None) -> str:
    """A weights file's registered name where it is one of the registry's files, found by its content when its
    digest is given (so a path from another checkout or machine is named too), else by its folder; else
    `name_or_path` as given. A sidecar then names the network, not one machine's path to it."""
    text = str(name_or_path)
    for folder in _folders():
        for candidate in sorted(folder.glob("*.safetensors")):
            if sha256 is not None and file_digest(candidate) == sha256:
                return candidate.stem
    path = Path(text)
    if path.suffix == ".safetensors" and path.is_file():
        for folder in _folders():
            if path.resolve().parent == folder.resolve():
                return path.stem
    return text


def default_predictor(nominal: str, system: str | None = None, policy_weights: str | Path | None = None,
                      depth: str = "estimated") -> str:
    """The collision predictor that guards a nominal pilot unless one is asked for. A predictor is for the pilot
    (and the hybrid) it was trained beside, so for the RL pilot it is the one the policy's sidecar names
    (`GUARDED_BY`: for this `system`, else for the pilot alone), and only a policy that names none gets
    DEFAULT_PREDICTOR's."""
    if nominal == "rl":
        policy = weights_path(policy_weights or DEFAULT_POLICY[depth])
        sidecar = policy.with_suffix(".json")
        if sidecar.is_file():
            guarded = read_json(sidecar, "restore it, or retrain the policy").get(GUARDED_BY) or {}
            if not isinstance(guarded, dict):
                raise WeightsError(f"{sidecar}: {GUARDED_BY!r} must map a system (or 'rl') to a predictor name, got "
                                   f"{guarded!r}; fix or remove it")
            for key in (system, "rl"):
                if key in guarded:
                    return _beside(str(guarded[key]), sidecar.parent)
            if guarded:
                log.warning("%s names no predictor for %s nor for the pilot alone ('rl'): %s guards it, trained "
                            "beside another pilot", sidecar, system, DEFAULT_PREDICTOR[nominal])
    return DEFAULT_PREDICTOR[nominal]


def _beside(name: str, folder: Path) -> str:
    """A registered name as it is; a relative file path read from the sidecar's folder, not the working one."""
    if (name.endswith(".safetensors") or "/" in name) and not Path(name).is_absolute():
        return str(folder / name)
    return name


@dataclass(frozen=True)
class Weights:
    """A weights file as read: its tensors and its sidecar (config, data, seeds, metrics, git revision)."""

    name: str
    kind: str
    path: Path
    tensors: dict[str, Any]
    sidecar: dict[str, Any]


def load_weights(name_or_path: str | Path, how_to_make: str = "") -> Weights:
    """Read a registered (or user's) weights file; WeightsError naming the file and how to make it."""
    path = weights_path(name_or_path)
    how = how_to_make or "monoavoid reproduce --retrain"
    tensors, sidecar = load_tensors(path, how)
    for key, tensor in tensors.items():
        if tensor.is_floating_point() and not bool(tensor.isfinite().all()):
            raise WeightsError(f"weights file {path} holds non-finite values (NaN or inf) in {key!r}; a network "
                               f"trained into NaN flies blind: remake it with `{how}`")
    return Weights(path.stem, weights_kind(path.stem), path, tensors, sidecar)
