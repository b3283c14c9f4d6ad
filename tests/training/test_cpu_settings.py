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
