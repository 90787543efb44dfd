"""A guard against compilation: every XLA compile inside the block fails the test.

The way optax's tests count compiles: JAX reports each backend compilation (with the
function's name) to ``jax.monitoring`` listeners, and ``jax.log_compiles`` logs it; the
block asserts that nothing was compiled, whatever function compiled it.
"""

import contextlib

import jax

BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"  # jax._src.dispatch.BACKEND_COMPILE_EVENT


@contextlib.contextmanager
def compiles():
    """Yields the list of the functions compiled inside the block, filled as they compile."""
    compiled: list[str] = []

    def listener(event, duration, **kwargs):
        if event == BACKEND_COMPILE:
            compiled.append(str(kwargs.get("fun_name", "?")))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        with jax.log_compiles():
            yield compiled
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


@contextlib.contextmanager
def no_compiles():
    """Fails (AssertionError naming what compiled) if anything compiles inside the block."""
    with compiles() as compiled:
        yield compiled
    assert not compiled, f"{len(compiled)} compilation(s) inside the block: {compiled}"
