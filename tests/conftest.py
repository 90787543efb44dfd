"""Strict numerics for every test (as equinox and diffrax do)."""

import os
import pathlib

import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")

MOCAP = pathlib.Path(os.environ.get("CROWDSYNC_MOCAP", pathlib.Path(__file__).resolve().parents[2] / "shared" / "mocap"))


@pytest.fixture(scope="session")
def mocap_dir() -> pathlib.Path:
    """The shared CMU clips (../shared/mocap beside the checkout); skips where absent."""
    if not MOCAP.is_dir():
        pytest.skip(f"shared mocap folder not found at {MOCAP} (set CROWDSYNC_MOCAP)")
    return MOCAP
