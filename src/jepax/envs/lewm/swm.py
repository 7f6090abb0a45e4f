"""Import stable-worldmodel 0.1.1's environments, on machines where its package cannot import.

`import stable_worldmodel` runs its package `__init__`, which imports the policy, solver and
world-model modules, and through them `torchvision`. PyPI's torchvision wheels are linked
against CUDA builds of PyTorch and fail to import beside a CPU build ("operator torchvision::nms
does not exist"), yet none of the four environments jepax uses needs torchvision. So:

1. try the ordinary import (a full GPU install with torchvision: nothing special happens);
2. otherwise register a bare `stable_worldmodel` package (its `__path__`, without running its
   `__init__`), import only `utils` and `spaces` (what the env modules use), and provide
   `stable_worldmodel.policy.BasePolicy` as the 0.1.1 class minus its image-transform helper
   (`_prepare_info`, the one method that needs torchvision and that the expert policies never
   call). Then `stable_worldmodel.envs` registers the gymnasium ids as usual.

Install (CPU): `pip install --no-deps stable-worldmodel==0.1.1` plus jepax's `[lewm]` extra
(loguru, opencv-python-headless, pygame, pymunk, shapely, ogbench); `scripts/setup.sh` does it.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import sys
import types
import warnings
from pathlib import Path
from typing import Any

SWM_VERSION = "0.1.1"
INSTALL_HINT = (
    "the LeWM environments need stable-worldmodel 0.1.1 and its env dependencies: "
    "`pip install --no-deps stable-worldmodel==0.1.1 && pip install -e '.[lewm]'` "
    "(scripts/setup.sh does both)"
)


class SWMUnavailable(ImportError):
    """stable-worldmodel 0.1.1 (or a dependency one environment needs) is not installed."""


def _version() -> str | None:
    try:
        return importlib.metadata.version("stable-worldmodel")
    except importlib.metadata.PackageNotFoundError:
        return None


class _BasePolicy:
    """stable_worldmodel.policy.BasePolicy (0.1.1) without its torchvision-based helper."""

    def __init__(self, **kwargs: Any) -> None:
        self.env = None
        self.type = "base"
        for arg, value in kwargs.items():
            setattr(self, arg, value)

    def get_action(self, obs: Any, **kwargs: Any):
        raise NotImplementedError

    def set_env(self, env: Any) -> None:
        self.env = env


def _bare_import(spec) -> types.ModuleType:
    pkg = types.ModuleType("stable_worldmodel")
    pkg.__path__ = list(spec.submodule_search_locations)
    pkg.__spec__ = spec
    pkg.__file__ = spec.origin
    sys.modules["stable_worldmodel"] = pkg
    try:
        for name in ("utils", "spaces"):
            setattr(pkg, name, importlib.import_module(f"stable_worldmodel.{name}"))
        policy = types.ModuleType("stable_worldmodel.policy")
        policy.BasePolicy = _BasePolicy
        sys.modules["stable_worldmodel.policy"] = policy
        pkg.policy = policy
        import warnings

        with warnings.catch_warnings():  # the Atari envs we never use
            warnings.filterwarnings("ignore", message="ale-py not found")
            pkg.envs = importlib.import_module("stable_worldmodel.envs")
    except Exception:
        for key in [
            k for k in sys.modules if k == "stable_worldmodel" or k.startswith("stable_worldmodel.")
        ]:
            del sys.modules[key]
        raise
    return pkg


_SWM: types.ModuleType | None = None

SWM_ENV_NOISE = (
    r".*Casting input x to numpy array",  # swm's variation spaces check Python lists
    r".*precision lowered by casting to float32",  # swm's float64 Box bounds
    r".*render_mode='rgb_array' that is not in the possible render_modes",  # swm's env specs
)
"""gymnasium warnings raised inside stable-worldmodel 0.1.1's own env code, which no argument of
ours avoids; silenced by message (``JEPAX_DEBUG=1`` shows them)."""


def _quiet_swm_envs() -> None:
    import os

    if os.environ.get("JEPAX_DEBUG", "") not in ("", "0"):
        return
    for message in SWM_ENV_NOISE:
        warnings.filterwarnings("ignore", message=message, category=UserWarning)


def load_swm() -> types.ModuleType:
    """The `stable_worldmodel` package with its environments registered in gymnasium.

    Raises:
        SWMUnavailable: not installed, another version, or a missing dependency (named).
    """
    global _SWM
    if _SWM is not None:
        return _SWM
    _quiet_swm_envs()
    version = _version()
    if version is None:
        raise SWMUnavailable(f"stable-worldmodel is not installed; {INSTALL_HINT}")
    if version != SWM_VERSION:
        raise SWMUnavailable(
            f"stable-worldmodel {version} is installed; jepax's LeWM adapters are written "
            f"against {SWM_VERSION} (later versions changed the env APIs); {INSTALL_HINT}"
        )
    spec = importlib.util.find_spec("stable_worldmodel")
    try:
        if importlib.util.find_spec("torchvision") is not None:
            try:
                import stable_worldmodel as swm  # the ordinary import (a torchvision install)

                _SWM = swm
                return swm
            except Exception:  # a torchvision that cannot import beside this torch
                for key in [k for k in sys.modules if k.startswith("stable_worldmodel")]:
                    del sys.modules[key]
        _SWM = _bare_import(spec)
    except ModuleNotFoundError as e:
        raise SWMUnavailable(
            f"stable-worldmodel needs the missing module {e.name!r}; {INSTALL_HINT}"
        ) from e
    return _SWM


def swm_available() -> tuple[bool, str]:
    """(True, "") when `load_swm` works, else (False, the reason): for skips and errors."""
    try:
        load_swm()
    except SWMUnavailable as e:
        return False, str(e)
    return True, ""


def require_module(name: str, env: str) -> None:
    """Raise SWMUnavailable naming `name` when environment `env`'s dependency is missing."""
    if importlib.util.find_spec(name) is None:
        raise SWMUnavailable(f"the {env} environment needs the module {name!r}; {INSTALL_HINT}")


def _bare_package(name: str, origin: str | None = None) -> types.ModuleType:
    """`name` registered as a package of swm's files without running its `__init__`."""
    if name in sys.modules:
        return sys.modules[name]
    parent, _, leaf = name.rpartition(".")
    base = sys.modules["stable_worldmodel"].__path__[0]
    pkg = types.ModuleType(name)
    pkg.__path__ = [str(Path(base, *name.split(".")[1:]))]
    sys.modules[name] = pkg
    setattr(sys.modules[parent], leaf, pkg)
    return pkg


_HALF_IMPORTED = ("stable_worldmodel.wm", "stable_worldmodel.data")


def load_swm_models() -> tuple[Any, Any]:
    """stable-worldmodel 0.1.1's own checkpoint functions: `(load_pretrained, save_pretrained)`
    of `stable_worldmodel.wm.utils`, with `stable_worldmodel.wm.lewm.LeWM` and
    `stable_worldmodel.wm.lewm.module.{Predictor, Embedder, MLP}` importable by Hydra.

    With a full install (torchvision, lancedb) this is the ordinary import. Otherwise the
    `wm`, `wm.lewm` and `data` packages are registered bare (their `__init__` imports the
    dataset formats, lancedb among them) and only the files a checkpoint needs are imported:
    `data/utils.py` (the cache directory), `wm/utils.py`, `wm/lewm/lewm.py`, `wm/lewm/module.py`.

    Raises:
        SWMUnavailable: stable-worldmodel 0.1.1 (or loguru / hydra) is not installed.
    """
    load_swm()
    try:
        from stable_worldmodel.wm.utils import load_pretrained, save_pretrained  # full install

        return load_pretrained, save_pretrained
    except Exception:  # a bare `stable_worldmodel`, or a package init that cannot import
        pass
    try:
        for key in [k for k in sys.modules if k.startswith(_HALF_IMPORTED)]:
            del sys.modules[key]  # what the failed ordinary import left behind
        data = _bare_package("stable_worldmodel.data")
        data_utils = importlib.import_module("stable_worldmodel.data.utils")
        data.get_cache_dir = data_utils.get_cache_dir
        data.ensure_dir_exists = data_utils.ensure_dir_exists
        _bare_package("stable_worldmodel.wm")
        lewm = _bare_package("stable_worldmodel.wm.lewm")
        lewm.module = importlib.import_module("stable_worldmodel.wm.lewm.module")
        lewm.LeWM = importlib.import_module("stable_worldmodel.wm.lewm.lewm").LeWM
        wm_utils = importlib.import_module("stable_worldmodel.wm.utils")
    except ModuleNotFoundError as e:
        raise SWMUnavailable(
            f"stable-worldmodel's checkpoint code needs the missing module {e.name!r}; "
            f"{INSTALL_HINT}"
        ) from e
    return wm_utils.load_pretrained, wm_utils.save_pretrained


def _import_policy_module() -> types.ModuleType:
    """stable-worldmodel 0.1.1's real `policy` module (WorldModelPolicy, PlanConfig) in place of
    the bare one `load_swm` registers. Where `torchvision` cannot import beside this torch,
    ``from torchvision import tv_tensors`` is answered, for that one import, by a module whose
    ``Image`` is `torch.as_tensor`: `BasePolicy._prepare_info` only wraps each frame in it before
    calling the image transform it is given, and nothing else of torchvision is used. The stand-in
    is removed from `sys.modules` right after the import."""
    import torch

    sys.modules.pop("stable_worldmodel.policy", None)
    try:
        import torchvision  # noqa: F401  (a working install: the ordinary import)

        stand_in = {}
    except Exception:
        tv = types.ModuleType("torchvision")
        tv.tv_tensors = types.ModuleType("torchvision.tv_tensors")
        tv.tv_tensors.Image = torch.as_tensor
        stand_in = {"torchvision": tv, "torchvision.tv_tensors": tv.tv_tensors}
    saved = {k: sys.modules.get(k) for k in stand_in}
    sys.modules.update(stand_in)
    try:
        policy = importlib.import_module("stable_worldmodel.policy")
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    sys.modules["stable_worldmodel"].policy = policy
    return policy


def load_swm_harness() -> types.SimpleNamespace:
    """stable-worldmodel 0.1.1's own evaluation harness, unchanged: ``World`` (its
    `World.evaluate(dataset=...)`), ``WorldModelPolicy``, ``PlanConfig``, ``CEMSolver``, the
    dataset readers ``HDF5Dataset`` / ``ConcatDataset`` and ``load_pretrained``.

    With a full install this is the ordinary import. Otherwise the packages are registered bare
    (as `load_swm_models` does; their `__init__` files import lancedb and torchvision) and the
    modules the harness needs are imported from swm's files (`_import_policy_module`).

    Raises:
        SWMUnavailable: stable-worldmodel 0.1.1 or one of the modules these files import is
            missing (named).
    """
    load_swm()
    load_pretrained, _ = load_swm_models()
    import os

    if os.environ.get("JEPAX_DEBUG", "") in ("", "0"):
        from loguru import logger

        logger.disable("stable_worldmodel")  # its info and warning lines (JEPAX_DEBUG: on)
    try:
        policy = sys.modules.get("stable_worldmodel.policy")
        if not hasattr(policy, "WorldModelPolicy"):  # the bare stand-in of `load_swm`
            policy = _import_policy_module()
        if "stable_worldmodel.data.formats" not in sys.modules:
            _bare_package("stable_worldmodel.data.formats")
        hdf5 = importlib.import_module("stable_worldmodel.data.formats.hdf5")
        dataset = importlib.import_module("stable_worldmodel.data.dataset")
        world = importlib.import_module("stable_worldmodel.world.world")
        cem = importlib.import_module("stable_worldmodel.solver.cem")
    except ModuleNotFoundError as e:
        raise SWMUnavailable(
            f"stable-worldmodel's evaluation harness needs the missing module {e.name!r}; "
            f"{INSTALL_HINT}"
        ) from e
    return types.SimpleNamespace(
        World=world.World,
        WorldModelPolicy=policy.WorldModelPolicy,
        PlanConfig=policy.PlanConfig,
        CEMSolver=cem.CEMSolver,
        HDF5Dataset=hdf5.HDF5Dataset,
        ConcatDataset=dataset.ConcatDataset,
        load_pretrained=load_pretrained,
    )
