"""XLA:CPU settings for training: set only for the CPU backend, and only the flags that the
installed jaxlib knows, since XLA aborts the whole process on a flag it does not know."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import mmap
import os
import pkgutil
from collections.abc import Sequence
from pathlib import Path

import jax

from lyapunav.errors import PresetError, located

#: XLA:CPU settings for these tiny networks: one thread per operation and XLA's own dot emitter
#: run a training step about 25% faster than Eigen's thread pool and the YNNPACK fusions
#: (measured on 2 cores, benchmarks/train_throughput.py). Results differ in the last bits.
CPU_XLA_FLAGS = ("--xla_cpu_multi_thread_eigen=false", "--xla_cpu_experimental_ynn_fusion_type=")
#: JAX plugins that give JAX another backend than the CPU.
ACCELERATOR_PLUGINS = ("cuda", "rocm", "tpu", "metal")


def use_fast_cpu_settings() -> bool:
    """Set ``XLA_FLAGS`` to those of :data:`CPU_XLA_FLAGS` that the installed jaxlib knows, when
    JAX will compute on the CPU and ``XLA_FLAGS`` is not set already.

    It must run before JAX's first computation in the process (``lyapunav train`` does). XLA
    aborts the process on a flag it does not know, so each flag is looked up in jaxlib's binaries
    first; with an accelerator plugin installed (and ``JAX_PLATFORMS`` not ``cpu``) nothing is set.
    Returns whether flags were set.
    """
    if "XLA_FLAGS" in os.environ or not _computes_on_cpu():
        return False
    known = known_xla_flags(CPU_XLA_FLAGS)
    if not known:
        return False
    os.environ["XLA_FLAGS"] = " ".join(known)
    return True


def _computes_on_cpu() -> bool:
    """Whether JAX's default backend will be the CPU, decided without initializing JAX."""
    platforms = os.environ.get("JAX_PLATFORMS", os.environ.get("JAX_PLATFORM_NAME", ""))
    if platforms:
        return platforms.split(",")[0].strip().lower() == "cpu"
    plugins = {entry.name.lower() for entry in importlib.metadata.entry_points(group="jax_plugins")}
    plugins |= {name.lower() for name in _plugin_modules()}
    return not any(kind in plugin for plugin in plugins for kind in ACCELERATOR_PLUGINS)


def _plugin_modules() -> list[str]:
    """The modules of the ``jax_plugins`` namespace package (how JAX's CUDA wheels register)."""
    try:
        namespace = importlib.import_module("jax_plugins")
    except ImportError:
        return []
    return [module.name for module in pkgutil.iter_modules(getattr(namespace, "__path__", []))]


def known_xla_flags(flags: Sequence[str]) -> list[str]:
    """The ``--name=value`` flags whose name occurs in the installed jaxlib's shared libraries."""
    names = {flag: flag.lstrip("-").split("=", 1)[0].encode() for flag in flags}
    found: set[bytes] = set()
    folder = Path(importlib.util.find_spec("jaxlib").origin).parent
    for library in sorted(folder.glob("*.so")) + sorted(folder.glob("*.pyd")):
        with (
            library.open("rb") as handle,
            mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as data,
        ):
            found |= {name for name in names.values() if name not in found and data.find(name) >= 0}
    return [flag for flag, name in names.items() if name in found]


#: ``--device`` choices and the JAX platform each selects (``gpu``: JAX's CUDA wheels, the
#: ``cuda`` extra; JAX's own "gpu" alias would also require ROCm's and oneAPI's plugins).
DEVICES = {"cpu": "cpu", "gpu": "cuda"}


def select_device(device: str | None) -> None:
    """Compute on ``device`` (``cpu`` or ``gpu``; None: what JAX finds, a GPU first), set before
    JAX's first computation (and before :func:`use_fast_cpu_settings`, which then sets nothing
    on the GPU path). Raises :class:`~lyapunav.errors.PresetError` naming ``--device`` for an
    unknown device, or for ``gpu`` where JAX finds none."""
    if device is None:
        return
    if device not in DEVICES:
        problem = f"'{device}' is not one of {', '.join(DEVICES)}"
        raise PresetError(located("--device", None, problem))
    platform = DEVICES[device]
    os.environ["JAX_PLATFORMS"] = platform
    jax.config.update("jax_platforms", platform)
    try:
        jax.devices(platform)
    except RuntimeError:
        problem = (
            f"{device}: JAX finds no {platform} device here (a GPU needs an NVIDIA driver and "
            "pip install 'lyapunav[cuda]')"
        )
        raise PresetError(located("--device", None, problem)) from None


def share_compiled_programs(folder: str | Path) -> bool:
    """Keep the XLA programs this process compiles in ``folder`` (JAX's persistent compilation
    cache) and use those found there, unless a cache is chosen already
    (``JAX_COMPILATION_CACHE_DIR``): the processes of a sweep (Ray's workers, a resumed sweep)
    then compile each program once. Returns whether it was set."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir:
        return False
    Path(folder).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    return True
