"""Model files that load without running anything stored in them.

SB3 keeps a model's attributes in the zip's ``data`` entry and cloudpickles every value JSON cannot
hold (spaces, classes, schedules); ``load_from_zip_file`` unpickles them, so a crafted file runs
code as it loads. diam's ``save`` still writes SB3's entries and adds ``diam.json``: the same
attributes as plain JSON, with a few tagged kinds (numeric arrays, tuples, deques, Box/Discrete
spaces, classes that diam, torch or SB3 have already imported, and objects that are plain state
such as the PID multipliers and SB3's schedules). ``load`` reads only ``diam.json`` and the
``.pth`` tensor entries (``torch.load(weights_only=True)``); the ``data`` entry is never decoded.
Any file that does not fit (no ``diam.json``, an unknown learner, a corrupt tensor entry,
weights of another shape) is refused with one ``DiamError`` line.
"""

from __future__ import annotations

import collections
import io
import json
import os
import re
import sys
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch as th
from gymnasium import spaces

from diam import checks
from diam.errors import DiamError

META_ENTRY = "diam.json"
FORMAT = "diam-model"
VERSION = 1
_TAG = "__diam__"
# Classes a file may name: only ones already imported, and only the kinds SB3 keeps references to
# (policies and their layers, optimizers, buffers), so a file cannot pick an arbitrary callable.
_TORCH_LAYERS, _TORCH_OPTIMIZERS = "torch.nn.modules.", "torch.optim."


def _qualified(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _plain_state_classes() -> dict[str, type]:
    """Objects stored as their ``__dict__`` and rebuilt without calling their constructor."""
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule

    from diam.algos.common.lagrangian import PIDLagrangian

    return {_qualified(c): c for c in (PIDLagrangian, ConstantSchedule, FloatSchedule, LinearSchedule)}


def _class_allowed(cls: type) -> bool:
    from stable_baselines3.common.buffers import BaseBuffer
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    module = cls.__module__
    if module.startswith("diam."):
        return issubclass(cls, (th.nn.Module, th.optim.Optimizer, BaseBuffer))
    if module.startswith("stable_baselines3."):
        return issubclass(cls, (BasePolicy, BaseFeaturesExtractor, BaseBuffer))
    return (module.startswith(_TORCH_LAYERS) and issubclass(cls, th.nn.Module)) or (
        module.startswith(_TORCH_OPTIMIZERS) and issubclass(cls, th.optim.Optimizer))


def _shadowing(cls: type, keys) -> list[str]:
    """Keys that would hide a method (or a dunder) of ``cls`` once put in an instance's ``__dict__``."""
    return [k for k in keys if not isinstance(k, str) or k.startswith("__") or callable(getattr(cls, k, None))]


def _one_line(exc: BaseException) -> str:
    text = re.sub(r"\s+", " ", str(exc)).strip() or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


# ------------------------------------------------------------------------------ JSON encoding
def encode(value: Any, where: str) -> Any:
    """``value`` as JSON-able data; ``where`` names it in the error for a value with no safe form."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic) and value.dtype.kind in "biuf":
        return value.item()
    if isinstance(value, list):
        return [encode(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, tuple):
        return {_TAG: "tuple", "items": [encode(v, f"{where}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, collections.deque):
        return {_TAG: "deque", "maxlen": value.maxlen, "items": [encode(v, f"{where}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, dict):
        if _TAG not in value and all(isinstance(k, str) for k in value):
            return {k: encode(v, f"{where}.{k}") for k, v in value.items()}
        return {_TAG: "dict", "items": [[encode(k, where), encode(v, f"{where}.{k}")] for k, v in value.items()]}
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        return {_TAG: "ndarray", "dtype": value.dtype.str, "shape": list(value.shape), "data": value.ravel().tolist()}
    if isinstance(value, spaces.Box):
        return {_TAG: "box", "low": encode(value.low, where), "high": encode(value.high, where), "dtype": value.dtype.str}
    if isinstance(value, spaces.Discrete):
        return {_TAG: "discrete", "n": int(value.n), "start": int(value.start)}
    if isinstance(value, type) and _class_allowed(value):
        return {_TAG: "class", "name": _qualified(value)}
    if _qualified(type(value)) in _plain_state_classes():
        return {_TAG: "object", "class": _qualified(type(value)), "state": encode(vars(value), where)}
    raise DiamError(f"cannot save attribute '{where}': a {type(value).__name__} has no safe form in a diam model file")


def _numeric_array(item: dict) -> np.ndarray:
    dtype = np.dtype(str(item["dtype"]))
    if dtype.kind not in "biuf":
        raise ValueError(f"array dtype {dtype} is not numeric")
    shape = tuple(int(n) for n in item["shape"])
    return np.asarray(item["data"], dtype=dtype).reshape(shape)


def _find_class(name: str) -> type:
    module, _, qualname = str(name).partition(":")
    obj: Any = sys.modules.get(module)  # never import: importing a module runs it
    for part in qualname.split("."):
        obj = getattr(obj, part, None)
    if not (isinstance(obj, type) and _class_allowed(obj)):
        raise ValueError(f"class {name} is not one a diam model may name")
    return obj


def decode(value: Any) -> Any:
    """The inverse of :func:`encode`; raises ``ValueError`` (or ``TypeError``/``KeyError``) on malformed data."""
    if isinstance(value, list):
        return [decode(v) for v in value]
    if not isinstance(value, dict):
        return value
    kind = value.get(_TAG)
    if kind is None:
        return {k: decode(v) for k, v in value.items()}
    if kind == "tuple":
        return tuple(decode(v) for v in value["items"])
    if kind == "deque":
        maxlen = value["maxlen"]
        return collections.deque((decode(v) for v in value["items"]), maxlen=None if maxlen is None else int(maxlen))
    if kind == "dict":
        return {decode(k): decode(v) for k, v in value["items"]}
    if kind == "ndarray":
        return _numeric_array(value)
    if kind == "box":
        low, high = decode(value["low"]), decode(value["high"])
        if not (isinstance(low, np.ndarray) and isinstance(high, np.ndarray)):
            raise ValueError("a Box space needs array bounds")
        return spaces.Box(low=low, high=high, dtype=np.dtype(str(value["dtype"])))
    if kind == "discrete":
        return spaces.Discrete(int(value["n"]), start=int(value["start"]))
    if kind == "class":
        return _find_class(value["name"])
    if kind == "object":
        cls = _plain_state_classes().get(value["class"])
        state = decode(value["state"])
        if cls is None or not isinstance(state, dict):
            raise ValueError(f"object of class {value['class']} is not one a diam model may hold")
        if _shadowing(cls, state):
            raise ValueError(f"{value['class']} state would replace its method {_shadowing(cls, state)[0]!r}")
        obj = cls.__new__(cls)
        obj.__dict__.update(state)
        return obj
    raise ValueError(f"unknown tagged value {kind!r}")


# ------------------------------------------------------------------------------------ saving
def _saved_attributes(model, exclude, include) -> dict[str, Any]:
    """The attributes SB3's ``save`` puts in ``data``: all but the excluded and the torch ones."""
    skip = set(exclude or []).union(model._excluded_save_params())
    if include is not None:
        skip -= set(include)
    state_dicts, tensors = model._get_torch_save_params()
    skip.update(name.split(".")[0] for name in [*state_dicts, *tensors])
    return {k: v for k, v in model.__dict__.items() if k not in skip}


def save_model(model, path, learner: str, exclude=None, include=None) -> None:
    """SB3's zip (``data``, ``.pth`` state dicts, version) plus ``diam.json`` with what load needs."""
    from stable_baselines3.common.base_class import BaseAlgorithm

    attrs = _saved_attributes(model, exclude, include)
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "learner": learner,
        "class": type(model).__name__,
        "attributes": {k: encode(v, k) for k, v in attrs.items()},
    }
    buf = io.BytesIO()
    BaseAlgorithm.save(model, buf, exclude=exclude, include=include)
    with zipfile.ZipFile(buf, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(META_ENTRY, json.dumps(meta))
    if not isinstance(path, (str, os.PathLike)):
        path.write(buf.getvalue())
        return
    path = Path(path)
    if path.suffix == "":  # SB3 adds the extension too
        path = path.with_suffix(".zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)  # a checkpoint killed mid-write leaves the previous file whole


# ----------------------------------------------------------------------------------- loading
@dataclass
class ModelFile:
    """A diam model zip read into memory: its name for messages, metadata and ``.pth`` entries."""

    name: str
    meta: dict[str, Any]
    entries: dict[str, bytes]

    @property
    def learner(self) -> str:
        return self.meta["learner"]

    def tensors(self, entry: str, device) -> Any:
        if entry not in self.entries:
            raise DiamError(f"cannot load {self.name}: it has no {entry} entry")
        try:
            return th.load(io.BytesIO(self.entries[entry]), map_location=device, weights_only=True)
        except Exception as exc:  # noqa: BLE001  (torch raises many kinds on a damaged entry)
            raise DiamError(f"cannot load {self.name}: {entry} is truncated or corrupt ({_one_line(exc)})") from None


def _resolve(path) -> Path:
    path = Path(path)
    if not path.exists() and path.suffix != ".zip" and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")  # SB3 finds "model" saved as "model.zip"
    if not path.exists():
        raise DiamError(f"model file {path} does not exist")
    if not path.is_file():
        raise DiamError(f"model path {path} is not a file")
    return path


# A model's tensors hardly compress (deflate gives float weights about 1.1x), so an entry that
# unpacks to many times its file is a zip bomb, not a model; small files get a fixed allowance.
_MAX_UNPACK_RATIO, _UNPACK_ALLOWANCE = 20, 64 * 2**20


def _check_entry_sizes(zf: zipfile.ZipFile, name: str, source) -> None:
    """Refuse, before reading, entries whose declared sizes a model file of this size cannot hold
    (zipfile reads no more than an entry declares, so the declared sizes bound the memory used)."""
    size = os.path.getsize(source) if isinstance(source, (str, os.PathLike)) else sum(i.compress_size for i in zf.infolist())
    unpacked = sum(i.file_size for i in zf.infolist() if i.filename == META_ENTRY or i.filename.endswith(".pth"))
    if unpacked > _UNPACK_ALLOWANCE + _MAX_UNPACK_RATIO * size:
        raise DiamError(f"cannot read {name} as a model file: its entries declare {unpacked / 2**20:.0f} MiB unpacked "
                        f"from a {size / 2**20:.1f} MiB file (a model's tensors do not compress like that)")


def _check_layer_sizes(f: "ModelFile", policy_kwargs: Any) -> None:
    """Refuse network sizes the file's tensors cannot hold before any network is built: two
    consecutive widths a, b of a layer list mean an a x b weight matrix, 4 bytes a number, which
    the file's ``.pth`` entries must contain (``net_arch=[40000, 40000]`` would allocate 6 GB)."""
    held = sum(len(b) for b in f.entries.values())

    def widths(value) -> list[list[int]]:
        if isinstance(value, dict):
            return [w for v in value.values() for w in widths(v)]
        if isinstance(value, (list, tuple)):
            if all(isinstance(x, int) and not isinstance(x, bool) for x in value):
                return [list(value)]
            return [w for v in value for w in widths(v)]
        return []

    for layer in widths(policy_kwargs):
        need = max((4 * a * b for a, b in zip(layer, layer[1:])), default=0)
        if need > held:
            raise DiamError(f"{f.name} has damaged diam metadata (layer sizes {layer} need {need / 2**20:.0f} MiB of "
                            f"weights; its tensors hold {held / 2**20:.1f} MiB)")


# The attributes diam itself reads from a loaded model (eval's verdicts, labels, the task), with
# the form each must have; an attribute of another form is damaged metadata, not a traceback later.
_ATTRIBUTE_FORMS: dict[str, tuple[str, Callable[[Any], bool]]] = {
    "n_costs": ("an integer >= 1", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1),
    "cost_names": ("a list of names", checks.is_names),
    "env_id": ("a task id (text)", lambda v: v is None or isinstance(v, str)),
    "algo_name": ("text", lambda v: isinstance(v, str)),
    "train_info": ("an object", lambda v: v is None or isinstance(v, dict)),
}


def _check_attribute_types(f: "ModelFile", attrs: dict[str, Any]) -> None:
    for key, (form, ok) in _ATTRIBUTE_FORMS.items():
        if key in attrs and not ok(attrs[key]):
            raise DiamError(f"{f.name} has damaged diam metadata ({key} must be {form}, got {attrs[key]!r})")


def read_model_file(path) -> ModelFile:
    """Open a model zip (path or binary file object) and check its diam metadata."""
    if isinstance(path, (str, os.PathLike)):
        path = _resolve(path)
        name, source = str(path), path
    else:
        name, source = getattr(path, "name", "the model file"), path
    try:
        with zipfile.ZipFile(source) as zf:
            names = zf.namelist()
            if META_ENTRY not in names:
                raise DiamError(f"{name} is not a diam model file (no {META_ENTRY}: made by another program or "
                                "an older diam; retrain it)")
            _check_entry_sizes(zf, name, source)
            meta = json.loads(zf.read(META_ENTRY))
            entries = {n: zf.read(n) for n in names if n.endswith(".pth")}
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, OSError, EOFError, ValueError, NotImplementedError,
            RuntimeError) as exc:  # (RuntimeError: an encrypted entry, or JSON nested too deep)
        raise DiamError(f"cannot read {name} as a model file: {_one_line(exc)}") from None
    ok = (isinstance(meta, dict) and meta.get("format") == FORMAT and isinstance(meta.get("version"), int)
          and isinstance(meta.get("learner"), str) and isinstance(meta.get("class"), str)
          and isinstance(meta.get("attributes"), dict))
    if not ok:
        raise DiamError(f"{name} has damaged diam metadata ({META_ENTRY} lacks format, learner or attributes)")
    if meta["version"] > VERSION:
        raise DiamError(f"{name} was written by a newer diam (model format {meta['version']}); upgrade diam")
    return ModelFile(name, meta, entries)


def non_finite_tensor(params: dict[str, Any]) -> tuple[str, str] | None:
    """The first (state dict, entry) of ``params`` (name -> state dict, as SB3's
    ``get_parameters``) whose floating-point tensor holds NaN or inf, or None."""
    for name, state in params.items():
        for key, t in (state.items() if isinstance(state, dict) else ()):
            if isinstance(t, th.Tensor) and t.is_floating_point() and not th.isfinite(t).all():
                return name, key
    return None


def _restore_tensors(model, f: ModelFile, device) -> None:
    from stable_baselines3.common.save_util import recursive_getattr, recursive_setattr

    state_dicts, tensor_names = model._get_torch_save_params()
    params = {name: f.tensors(f"{name}.pth", device) for name in state_dicts}
    if (bad := non_finite_tensor(params)) is not None:  # a NaN weight acts NaN (the env then fails on a bare assert)
        raise DiamError(f"cannot load {f.name}: its weights {bad[0]}.{bad[1]} hold NaN or inf")
    try:
        model.set_parameters(params, exact_match=True, device=device)
    except (RuntimeError, ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
        raise DiamError(f"cannot load {f.name}: its weights do not fit a {type(model).__name__} ({_one_line(exc)})") from None
    if not tensor_names:
        return
    saved = f.tensors("pytorch_variables.pth", device)
    for name in tensor_names:
        current = recursive_getattr(model, name)
        value = saved.get(name) if isinstance(saved, dict) else None
        if current is None and value is None:  # an optional variable this model does not use (SB3 skips it too)
            continue
        if not isinstance(value, th.Tensor) or current is None or value.shape != current.shape:
            raise DiamError(f"cannot load {f.name}: its tensor '{name}' is missing or has the wrong shape")
        recursive_setattr(model, f"{name}.data", value.data)


def load_model(cls, path, env=None, device="auto", custom_objects=None, force_reset=True, **kwargs):
    """``cls.load`` without unpickling: rebuild from ``diam.json`` and the ``.pth`` entries.

    Follows SB3's ``BaseAlgorithm.load``: ``env`` must match the saved spaces (and resets the last
    observation when ``force_reset``), ``custom_objects`` and ``kwargs`` replace saved attributes.
    """
    from stable_baselines3.common.utils import check_for_correct_spaces, get_device

    f = read_model_file(path)
    if f.meta["class"] != cls.__name__:
        raise DiamError(f"{f.name} holds a {f.learner} model ({f.meta['class']}), not a {cls.__name__}")
    try:
        attrs = {k: decode(v) for k, v in f.meta["attributes"].items()}
    except (ValueError, TypeError, KeyError, AttributeError, AssertionError, RecursionError) as exc:
        raise DiamError(f"{f.name} has damaged diam metadata ({_one_line(exc)})") from None
    # An attribute must not shadow a method (load calls _setup_model on the instance).
    shadowing = _shadowing(cls, attrs)
    if shadowing:
        raise DiamError(f"{f.name} has damaged diam metadata (attribute '{shadowing[0]}' would replace a method)")
    attrs.update(custom_objects or {})
    if "cost_limits" in attrs:  # a limit <= 0 or NaN would make every verdict of `diam eval` nonsense
        try:
            checks.cost_limits(attrs["cost_limits"])
        except DiamError as exc:
            raise DiamError(f"{f.name} has damaged diam metadata ({exc})") from None
    _check_attribute_types(f, attrs)
    _check_layer_sizes(f, attrs.get("policy_kwargs"))
    obs_space, act_space = attrs.get("observation_space"), attrs.get("action_space")
    if not isinstance(obs_space, spaces.Space) or not isinstance(act_space, spaces.Space) or "policy_class" not in attrs:
        raise DiamError(f"{f.name} has damaged diam metadata (no observation/action space or policy class)")
    if "policy_kwargs" in kwargs and kwargs["policy_kwargs"] != attrs.get("policy_kwargs"):
        raise DiamError(f"the policy_kwargs given differ from the ones saved in {f.name}: {attrs.get('policy_kwargs')}")
    if env is not None:
        env = cls._wrap_env(env, attrs.get("verbose", 0))
        try:
            check_for_correct_spaces(env, obs_space, act_space)
        except ValueError as exc:
            raise DiamError(f"{f.name} does not fit this env: {_one_line(exc)}") from None
        if force_reset:
            attrs["_last_obs"] = None  # the env must be reset before training (SB3 issue 597)
        attrs["n_envs"] = env.num_envs
    device = get_device(device)
    try:
        model = cls(policy=attrs["policy_class"], env=env, device=device, _init_setup_model=False)
        model.__dict__.update(attrs)
        model.__dict__.update(kwargs)
        model._setup_model()
    except DiamError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError, IndexError, RuntimeError, AssertionError) as exc:
        raise DiamError(f"cannot load {f.name}: its metadata does not build a {cls.__name__} "
                        f"({type(exc).__name__}: {_one_line(exc)})") from None
    _restore_tensors(model, f, device)
    if model.use_sde:
        model.policy.reset_noise()
    return model
