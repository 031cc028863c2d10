"""A ChainerRL 0.7 PPO checkpoint (`agent.save`) as the study's agent: the authors' released one.

The folder holds `model.npz` (the policy `pi/...` and the value function `v/...`),
`obs_normalizer.npz` and optionally `optimizer.npz` (Adam's moments per parameter). They are
read with numpy's `allow_pickle=False`: nothing is unpickled. ChainerRL's formulas, which the
study's agent with `--recipe authors` and `--ppo.obs-norm-epsilon 1e-2` computes:

    x_n  = clip((x - mean) * (var + 1e-2) ** -0.5, -5, 5)          EmpiricalNormalization
    mu   = tanh(W3 tanh(W2 tanh(W1 tanh(W0 x_n + b0) + b1) + b2) + b3)   bound_mean=True, in [-1, 1]
    var  = softplus(var_param)                                       state-independent variance
    V    = Wo relu(W2 relu(W1 relu(W0 x_n + b0) + b1) + b2) + bo     the value MLP

Chainer's W is (out, in), as torch's. docs/method.md, "The authors' released agent", says what
the files tell about how that agent was trained.
"""

from __future__ import annotations

import hashlib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FILES = ("model.npz", "obs_normalizer.npz", "optimizer.npz")
"""the checkpoint's files; optimizer.npz may be missing"""
RELEASED_SHA256 = {
    "model.npz": "5b5d6d141ab8ee3ed88a17e5c3b29928388171c440af5cce615df93e534503d4",
    "obs_normalizer.npz": "2ae73bbb3c5303181a13169c878abd28b2d65358acf7766b2efa2116b680dfed",
    "optimizer.npz": "04fc3ebc64bcdd2aca5231a246113fdc3addbf7bb878ddd606982c1f20cb4d48",
}
"""the files of the agent the authors released (folder PPOLunarLanderContinuous-v2 of
xylee95/Spatiotemporal-Attack-On-Deep-RL-Agents, commit d2c663a): an import says whether it holds them"""
OBS_SIZE, ACTION_SIZE, HIDDEN = 8, 2, (128, 128, 128)
"""LunarLanderContinuous's sizes and the authors' 3 x 128 networks"""

# chainer parameter name -> the study's state-dict key (ActorCritic, architecture 'separate'),
# in the order of ActorCritic.parameters(), the module's own parameter first (FlatAdam's flat
# buffer follows that order).
_LINEARS = [
    *[(f"pi/hidden_layers/{i}", f"policy_net.{2 * i}") for i in range(len(HIDDEN))],
    (f"pi/hidden_layers/{len(HIDDEN)}", "mean_head"),
    *[(f"v/hidden_layers/{i}", f"value_net.{2 * i}") for i in range(len(HIDDEN))],
    ("v/output", "value_head"),
]
PARAMETERS = [("pi/var_param", "var_param")] + [(f"{chainer}/{w}", f"{ours}.{t}") for chainer, ours in _LINEARS
                                                for w, t in (("W", "weight"), ("b", "bias"))]
"""(chainer name, state-dict key) of every parameter, in ActorCritic.parameters() order"""


def _shapes() -> dict[str, tuple[int, ...]]:
    widths = (OBS_SIZE, *HIDDEN)
    shapes = {}
    for net in ("pi", "v"):
        for i in range(len(HIDDEN)):
            shapes[f"{net}/hidden_layers/{i}/W"] = (widths[i + 1], widths[i])
            shapes[f"{net}/hidden_layers/{i}/b"] = (widths[i + 1],)
    shapes[f"pi/hidden_layers/{len(HIDDEN)}/W"] = (ACTION_SIZE, HIDDEN[-1])
    shapes[f"pi/hidden_layers/{len(HIDDEN)}/b"] = (ACTION_SIZE,)
    shapes["pi/var_param"] = (ACTION_SIZE,)
    shapes["v/output/W"] = (1, HIDDEN[-1])
    shapes["v/output/b"] = (1,)
    return shapes


MODEL_SHAPES = _shapes()
NORMALIZER_SHAPES = {"_mean": (1, OBS_SIZE), "_var": (1, OBS_SIZE), "count": ()}


class CheckpointError(ValueError):
    """The folder is not a ChainerRL PPO checkpoint of the authors' layout; the message says why."""


@dataclass(frozen=True)
class Checkpoint:
    """The arrays of a checkpoint folder, checked against the layout."""

    folder: Path
    model: dict[str, np.ndarray]
    normalizer: dict[str, np.ndarray]
    optimizer: dict[str, np.ndarray] | None
    """None when the folder has no optimizer.npz"""
    sha256: dict[str, str]
    """file name -> its sha256, of the files read"""

    @property
    def updates(self) -> int | None:
        """PPO updates of 2,048 samples behind the normaliser's count (None if it is not a multiple)."""
        count = int(self.normalizer["count"])
        return count // 2048 if count % 2048 == 0 else None


ZIP_MAGIC = b"PK\x03\x04"
"""the first bytes of a zip archive (an .npz is one); a pickle starts with 0x80 (protocol 2 and later)"""


def _read_npz(path: Path, shapes: dict[str, tuple[int, ...]], extra_ok: bool = False) -> dict[str, np.ndarray]:
    """The arrays of an .npz, checked against `shapes`; CheckpointError in one line naming the file and
    what is wrong: missing, not a zip, cut short, a pickle, missing or unexpected keys, wrong shapes."""
    try:
        head = path.open("rb").read(4)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing") from None
    if head[:1] == b"\x80":
        raise CheckpointError(f"{path}: a Python pickle, not an .npz; refused (loading a pickle can run code)")
    if head != ZIP_MAGIC:
        raise CheckpointError(f"{path}: not an .npz (a numpy zip archive); it starts with {head!r}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (zipfile.BadZipFile, EOFError, OSError) as error:
        raise CheckpointError(f"{path}: not a complete .npz (cut short or damaged: {error})") from None
    except ValueError:  # an object array: numpy would need pickle for it
        raise CheckpointError(f"{path}: holds object arrays, which only a pickle could load; refused") from None
    missing = [key for key in shapes if key not in arrays]
    unexpected = [] if extra_ok else [key for key in arrays if key not in shapes]
    wrong = [f"{key} {tuple(arrays[key].shape)} (expected {shapes[key]})" for key in shapes
             if key in arrays and tuple(arrays[key].shape) != shapes[key]]
    problems = []
    if missing:
        problems.append("missing " + ", ".join(missing))
    if unexpected:
        problems.append("unexpected " + ", ".join(unexpected))
    if wrong:
        problems.append("wrong shape: " + ", ".join(wrong))
    if problems:
        raise CheckpointError(f"{path}: " + "; ".join(problems))
    return arrays


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def check_network(config) -> None:
    """CheckpointError unless `config` (a RunConfig) builds the checkpoint's network: separate 3 x 128
    policy and value MLPs, the bounded tanh-softplus head."""
    ppo = config.ppo
    wanted = {"architecture": "separate", "hidden_sizes": HIDDEN, "policy_head": "tanh-softplus"}
    clashes = [f"--ppo.{key.replace('_', '-')} {getattr(ppo, key)} (the checkpoint's: {value})"
               for key, value in wanted.items() if tuple(getattr(ppo, key)) != value and getattr(ppo, key) != value]
    if clashes:
        raise CheckpointError("the checkpoint's network is not this config's; leave out " + ", ".join(clashes))


def find_checkpoint(folder: Path) -> Path:
    """The folder that holds model.npz: `folder` itself, or its one subfolder that does (the authors'
    repository keeps it in PPOLunarLanderContinuous-v2/); CheckpointError saying where it looked."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CheckpointError(f"{folder}: not a folder (the folder holding {', '.join(FILES)})")
    if (folder / "model.npz").exists():
        return folder
    below = sorted(path.parent for path in folder.glob("*/model.npz"))
    if len(below) == 1:
        return below[0]
    if below:
        raise CheckpointError(f"{folder}: no model.npz, and {len(below)} subfolders hold one "
                              f"({', '.join(p.name for p in below)}); name the one to import")
    raise CheckpointError(f"{folder}: no model.npz there or in a subfolder (the folder holding {', '.join(FILES)}, "
                          "e.g. PPOLunarLanderContinuous-v2 of the authors' repository)")


def read_checkpoint(folder: Path) -> Checkpoint:
    """Read and check a checkpoint folder (or its one subfolder that holds it, find_checkpoint);
    CheckpointError names the file and every missing, unexpected or wrongly shaped key."""
    folder = find_checkpoint(folder)
    model = _read_npz(folder / "model.npz", MODEL_SHAPES)
    normalizer = _read_npz(folder / "obs_normalizer.npz", NORMALIZER_SHAPES)
    optimizer = None
    names = ["model.npz", "obs_normalizer.npz"]
    if (folder / "optimizer.npz").exists():
        moments = {f"{name}/{m}": shape for name, shape in MODEL_SHAPES.items() for m in ("m", "v")}
        optimizer = _read_npz(folder / "optimizer.npz", {**moments, "t": ()}, extra_ok=True)
        names.append("optimizer.npz")
    return Checkpoint(folder, model, normalizer, optimizer, {name: sha256(folder / name) for name in names})


def agent_state(checkpoint: Checkpoint) -> dict:
    """The study's ActorCritic state dict (recipe authors' architecture) holding the checkpoint."""
    import torch

    state = {ours: torch.from_numpy(np.array(checkpoint.model[chainer], dtype=np.float32))
             for chainer, ours in PARAMETERS}
    state["normalizer.mean"] = torch.from_numpy(checkpoint.normalizer["_mean"][0].astype(np.float64))
    state["normalizer.var"] = torch.from_numpy(checkpoint.normalizer["_var"][0].astype(np.float64))
    state["normalizer.count"] = torch.tensor(float(checkpoint.normalizer["count"]), dtype=torch.float64)
    return state


def optimizer_state(checkpoint: Checkpoint) -> dict:
    """Adam's moments as FlatAdam.state_dict() (flat, in ActorCritic.parameters() order) and its step count.

    Chainer's Adam keeps m and v as torch's does (uncorrected); it applies the bias correction to
    the step size and adds eps to sqrt(v) before it, torch after: a difference of eps / sqrt(1 - 0.999^t),
    nothing at the released agent's t = 94,080."""
    import torch

    if checkpoint.optimizer is None:
        raise CheckpointError(f"{checkpoint.folder}: no optimizer.npz")
    flat = {m: np.concatenate([checkpoint.optimizer[f"{chainer}/{m}"].astype(np.float32).ravel()
                               for chainer, _ in PARAMETERS]) for m in ("m", "v")}
    return {"exp_avg": torch.from_numpy(flat["m"]), "exp_avg_sq": torch.from_numpy(flat["v"]),
            "steps": torch.tensor(int(checkpoint.optimizer["t"]), dtype=torch.int64)}


def reference_forward(checkpoint: Checkpoint, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ChainerRL's formulas in float64 numpy: raw obs (n, 8) -> mean (n, 2), std (2,), value (n,).

    The check the loader is tested against (tests/test_chainerrl.py), written from the formulas
    above, not from the study's modules."""
    m = {key: value.astype(np.float64) for key, value in checkpoint.model.items()}
    mean = checkpoint.normalizer["_mean"].astype(np.float64)
    var = checkpoint.normalizer["_var"].astype(np.float64)
    x = np.clip((np.asarray(obs, dtype=np.float64) - mean) * (var + 1e-2) ** -0.5, -5.0, 5.0)
    h = x
    for i in range(len(HIDDEN)):
        h = np.tanh(h @ m[f"pi/hidden_layers/{i}/W"].T + m[f"pi/hidden_layers/{i}/b"])
    last = len(HIDDEN)
    policy_mean = np.tanh(h @ m[f"pi/hidden_layers/{last}/W"].T + m[f"pi/hidden_layers/{last}/b"])
    std = np.sqrt(np.logaddexp(0.0, m["pi/var_param"]))
    h = x
    for i in range(len(HIDDEN)):
        h = np.maximum(h @ m[f"v/hidden_layers/{i}/W"].T + m[f"v/hidden_layers/{i}/b"], 0.0)
    value = (h @ m["v/output/W"].T + m["v/output/b"])[:, 0]
    return policy_mean, std, value


def write_synthetic(folder: Path, seed: int = 0, optimizer: bool = True) -> Path:
    """A checkpoint of the released layout with random weights (the tests' stand-in: the released
    files are not the project's to commit)."""
    rng = np.random.default_rng(seed)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    model = {key: (rng.standard_normal(shape) / np.sqrt(shape[-1] if len(shape) > 1 else 4)).astype(np.float32)
             for key, shape in MODEL_SHAPES.items()}
    np.savez(folder / "model.npz", **model)
    np.savez(folder / "obs_normalizer.npz", _mean=rng.standard_normal((1, OBS_SIZE)).astype(np.float32),
             _var=rng.uniform(0.01, 2.0, (1, OBS_SIZE)).astype(np.float32), count=np.int64(602_112))
    if optimizer:
        moments = {}
        for key, shape in MODEL_SHAPES.items():
            moments[f"{key}/m"] = (0.01 * rng.standard_normal(shape)).astype(np.float32)
            moments[f"{key}/v"] = rng.uniform(0.0, 1.0, shape).astype(np.float32)
            moments[f"{key}/t"] = np.int64(94_080)
        np.savez(folder / "optimizer.npz", t=np.int64(94_080), epoch=np.int64(0), **moments)
    return folder
