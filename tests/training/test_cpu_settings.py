"""The XLA:CPU flags of training: set only for the CPU backend and only those jaxlib knows, since
XLA aborts the whole process on a flag it does not know."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from lyapunav.training import xla


def test_only_flags_the_installed_jaxlib_knows():
    bogus = "--xla_cpu_no_such_flag_in_any_jaxlib=true"
    assert xla.known_xla_flags([*xla.CPU_XLA_FLAGS, bogus]) == list(xla.CPU_XLA_FLAGS)


def test_the_flags_it_sets_start_jax(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert xla.use_fast_cpu_settings()
    flags = os.environ["XLA_FLAGS"]
    code = "import jax, jax.numpy as jnp; print(float(jnp.ones(3).sum()))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "3.0"
    assert flags.split() == list(xla.CPU_XLA_FLAGS)


@pytest.mark.parametrize(
    ("platforms", "expected"), [("cpu", True), ("cuda", False), ("gpu,cpu", False)]
)
def test_not_for_another_backend(monkeypatch, platforms, expected):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setenv("JAX_PLATFORMS", platforms)
    assert xla.use_fast_cpu_settings() is expected
    assert ("XLA_FLAGS" in os.environ) is expected


def test_an_installed_accelerator_plugin_keeps_the_flags_off(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv("JAX_PLATFORMS", raising=False)
    monkeypatch.delenv("JAX_PLATFORM_NAME", raising=False)
    monkeypatch.setattr(xla, "_plugin_modules", lambda: ["xla_cuda12"])
    assert not xla.use_fast_cpu_settings()
    assert "XLA_FLAGS" not in os.environ


def test_a_user_setting_wins(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")
    assert not xla.use_fast_cpu_settings()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=true"


# -- --device: the platform, chosen before JAX's first computation ---------------------------


@pytest.fixture
def _platform_kept(monkeypatch):
    """select_device sets JAX_PLATFORMS and JAX's config: both as they were afterwards."""
    import jax

    monkeypatch.setenv("JAX_PLATFORMS", os.environ.get("JAX_PLATFORMS", ""))
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    before = jax.config.jax_platforms
    yield
    jax.config.update("jax_platforms", before)


def _has_cuda() -> bool:
    import jax

    try:
        return bool(jax.devices("cuda"))
    except RuntimeError:
        return False


@pytest.mark.usefixtures("_platform_kept")
def test_device_cpu_selects_the_cpu_and_its_flags():
    xla.select_device("cpu")
    assert os.environ["JAX_PLATFORMS"] == "cpu"
    assert xla.use_fast_cpu_settings()
    xla.select_device(None)  # what JAX finds: nothing changed
    assert os.environ["JAX_PLATFORMS"] == "cpu"


@pytest.mark.usefixtures("_platform_kept")
def test_device_gpu_sets_nothing_cpu_specific(monkeypatch):
    import jax

    monkeypatch.setattr(jax, "devices", lambda platform=None: ["a GPU"])  # as if JAX found one
    xla.select_device("gpu")
    assert os.environ["JAX_PLATFORMS"] == "cuda"
    assert not xla.use_fast_cpu_settings() and "XLA_FLAGS" not in os.environ


@pytest.mark.skipif(_has_cuda(), reason="this machine has a GPU")
@pytest.mark.usefixtures("_platform_kept")
def test_device_gpu_without_one_is_one_line_naming_the_option(tmp_path, capsys):
    from lyapunav.cli import main
    from lyapunav.errors import PresetError

    with pytest.raises(PresetError, match=r"^--device: gpu: JAX finds no cuda device"):
        xla.select_device("gpu")
    with pytest.raises(PresetError, match=r"^--device: 'tpu' is not one of cpu, gpu$"):
        xla.select_device("tpu")
    out = tmp_path / "analysis"
    for command in (["analyze", "steer-to-target"], ["train", "--steps", "10"]):
        assert main([*command, "--device", "gpu", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--device: gpu" in err[0] and "lyapunav[cuda]" in err[0]
        assert not out.exists()


def test_a_sweep_shares_its_compiled_programs_unless_a_cache_is_chosen(tmp_path):
    """share_compiled_programs sets JAX's persistent cache to the folder, where the programs
    compiled then land; a cache already chosen (JAX_COMPILATION_CACHE_DIR) is left alone."""
    code = (
        "import sys, jax, jax.numpy as jnp\n"
        "from lyapunav.training.xla import share_compiled_programs\n"
        "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0)\n"
        "print(share_compiled_programs(sys.argv[1]))\n"
        "jax.jit(lambda x: jnp.sin(x) * 2)(jnp.ones(3)).block_until_ready()\n"
    )
    environment = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    folder = tmp_path / "compiled"
    done = subprocess.run([sys.executable, "-c", code, str(folder)], env=environment,
                          capture_output=True, text=True, check=True)  # fmt: skip
    assert done.stdout.strip() == "True" and any(folder.iterdir())
    chosen = {**environment, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "chosen")}
    other = tmp_path / "other"
    done = subprocess.run([sys.executable, "-c", code, str(other)], env=chosen,
                          capture_output=True, text=True, check=True)  # fmt: skip
    assert done.stdout.strip() == "False" and not other.exists()
