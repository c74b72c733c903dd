"""Model checkpoints that load without running code.

A checkpoint is a ``torch.save`` zip archive of plain data only: a dict of str, int, float,
bool, lists, dicts and tensors:

    format: "kiip-model", version: 1, kind: "fg" | "fg-ol" | "ol-e2e" | "fg-base",
    arch: the network's constructor ints (``module.arch``), class_names: [str],
    state_dict: {name: tensor}, openset: {means, scale, thresholds} tensors or absent,
    openset_type: "features" (openset.py) | "shape-match" (shape_match.py; absent: features),
    metrics: {str: number | str}, input_frame: "gripper" | "canonical" (absent in older
    files: "gripper"), crop: {grid_origin_G_m, voxel_size_m} of the training grids
    (learning/crop.py; absent: not known), sha256: hex digest of every tensor's name, dtype, shape and
    bytes (zip entries carry no checksum torch checks: flipped bytes inside a weight would load)

It is read with ``torch.load(weights_only=True)``: torch's restricted unpickler, which builds
only tensors and those plain types and never imports or calls anything named in the file. A
file that carries other pickled objects (a whole pickled module, a class, a ``__reduce__``
payload) is refused, as is a corrupt, truncated or malformed file; every refusal is a
CheckpointError naming the file.
"""

from __future__ import annotations

import hashlib
import io
import pickle
import zipfile
from pathlib import Path

import torch

from kiip_drake.atomic import write_bytes_atomic
from kiip_drake.learning.crop import validate_crop
from kiip_drake.learning.frames import FRAMES
from kiip_drake.learning.model import TrainedModel
from kiip_drake.learning.networks import build_network
from kiip_drake.learning.openset import OpenSetDetector
from kiip_drake.learning.shape_match import ShapeMatchDetector

FORMAT = "kiip-model"
VERSION = 1
KINDS = ("fg-base", "fg", "fg-ol", "ol-e2e")


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, unsafe or malformed."""


def _plain(value, where):
    """Checks ``value`` is JSON-like plain data (what metrics may hold)."""
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(v, where) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v, where) for k, v in value.items()}
    raise TypeError(f"{where}: {type(value).__name__} is not plain data")


def _digest(payload: dict) -> str:
    h = hashlib.sha256()
    tensors = dict(payload["state_dict"])
    tensors.update({f"openset.{k}": v for k, v in payload.get("openset", {}).items()})
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def to_payload(model: TrainedModel) -> dict:
    payload = {
        "format": FORMAT, "version": VERSION, "kind": model.kind,
        "arch": _plain(model.module.arch, "arch"), "class_names": list(model.class_names),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.module.state_dict().items()},
        "metrics": _plain(model.metrics, "metrics"),
        "input_frame": str(model.input_frame),
    }
    if model.crop is not None:
        payload["crop"] = validate_crop(model.crop)
    if model.openset is not None:
        payload["openset"] = model.openset.to_payload()
        payload["openset_type"] = ("shape-match" if isinstance(model.openset, ShapeMatchDetector)
                                   else "features")
    payload["sha256"] = _digest(payload)
    return payload


def checkpoint_bytes(model: TrainedModel) -> bytes:
    """The checkpoint of ``model`` as bytes (what the object library stores)."""
    buf = io.BytesIO()
    torch.save(to_payload(model), buf)
    return buf.getvalue()


def save_checkpoint(path, model: TrainedModel) -> Path:
    """Writes ``model``'s checkpoint to ``path`` atomically (temporary file + rename)."""
    return write_bytes_atomic(path, checkpoint_bytes(model))


def load_checkpoint(source, *, name: str | None = None) -> TrainedModel:
    """Loads a checkpoint from a path or from bytes (``name`` then names it in errors)."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        data, name = bytes(source), name or "<checkpoint bytes>"
    else:
        path = Path(source)
        name = name or str(path)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise CheckpointError(f"{name}: no such checkpoint file") from None
        except OSError as e:
            raise CheckpointError(f"{name}: cannot read the checkpoint ({e})") from e
    payload = _safe_load(data, name)
    return _from_payload(payload, name)


def _safe_load(data: bytes, name: str):
    if not data:
        raise CheckpointError(f"{name}: the checkpoint is empty (0 bytes)")
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        text = str(e)
        if "Weights only load failed" in text or "Unsupported" in text or "global" in text:
            first = next((ln for ln in text.splitlines() if "Unsupported" in ln
                          or "GLOBAL" in ln), "").strip()
            raise CheckpointError(
                f"{name}: refused: the checkpoint carries pickled Python objects, which could "
                f"run code when loaded; only tensors and plain data are accepted "
                f"(torch.load weights_only=True){': ' + first if first else ''}") from None
        raise CheckpointError(f"{name}: corrupt checkpoint ({text.splitlines()[0]})") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, ValueError, OSError, KeyError,
            IndexError, TypeError, AttributeError) as e:
        first = (str(e).splitlines() or [""])[0]
        raise CheckpointError(f"{name}: corrupt or truncated checkpoint "
                              f"({type(e).__name__}: {first})") from None


def _from_payload(p, name: str) -> TrainedModel:
    def bad(msg):
        return CheckpointError(f"{name}: not a kiip model checkpoint: {msg}")

    if not isinstance(p, dict) or p.get("format") != FORMAT:
        raise bad(f"format is {p.get('format') if isinstance(p, dict) else type(p).__name__!r}"
                  f", expected {FORMAT!r}")
    if p.get("version") != VERSION:
        raise bad(f"version {p.get('version')!r}, this code reads version {VERSION}")
    kind = p.get("kind")
    if kind not in KINDS:
        raise bad(f"kind {kind!r}, expected one of {KINDS}")
    names, arch, state = p.get("class_names"), p.get("arch"), p.get("state_dict")
    if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
        raise bad("class_names must be a non-empty list of strings")
    if not isinstance(arch, dict) or not isinstance(state, dict) or not all(
            isinstance(v, torch.Tensor) for v in state.values()):
        raise bad("arch must be a dict and state_dict a dict of tensors")
    frame = p.get("input_frame", "gripper")
    if frame not in FRAMES:
        raise bad(f"input_frame {frame!r}, expected one of {FRAMES}")
    opens = p.get("openset", {})
    if not isinstance(opens, dict) or not all(isinstance(v, torch.Tensor)
                                              for v in opens.values()):
        raise bad("openset must be a dict of tensors")
    if p.get("sha256") != _digest(p):
        raise CheckpointError(f"{name}: corrupt checkpoint: the weights do not match the "
                              "checksum stored with them")
    try:
        if kind == "fg":
            arch = {**arch, "train_features": state.get("train_features"),
                    "train_labels": state.get("train_labels")}
        module = build_network(kind, arch)
        module.load_state_dict(state, strict=True)
    except (TypeError, ValueError, RuntimeError, KeyError) as e:
        raise bad(f"the weights do not fit the network ({type(e).__name__}: "
                  f"{(str(e).splitlines() or [''])[0]})") from None
    n_out = arch.get("num_classes")
    if n_out != len(names):
        raise bad(f"{len(names)} class names for a network with {n_out} outputs")
    openset = None
    if "openset" in p:
        try:
            kind_os = p.get("openset_type", "features")
            if kind_os not in ("features", "shape-match"):
                raise ValueError(f"openset_type {kind_os!r}")
            openset = (ShapeMatchDetector if kind_os == "shape-match"
                       else OpenSetDetector).from_payload(p["openset"])
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise bad(f"malformed open-set detector ({e})") from None
    crop = None
    if p.get("crop") is not None:
        try:
            crop = validate_crop(p["crop"])
        except ValueError as e:
            raise bad(str(e)) from None
    module.eval()
    return TrainedModel(kind, module, names, openset, dict(p.get("metrics") or {}),
                        input_frame=frame, crop=crop)
