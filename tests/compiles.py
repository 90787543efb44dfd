"""A guard against compilation: every new executable built inside the block fails the test.

The way optax's tests count compiles: JAX reports each lowering to MLIR and each backend
compilation (with the function's name) to ``jax.monitoring`` listeners, and
``jax.log_compiles`` logs them; the block asserts that nothing was built, whatever
function built it. Lowerings are counted too, so a new executable is caught even when a
persistent compilation cache spares the backend compile.
"""

import contextlib

import jax

# jax._src.dispatch.JAXPR_TO_MLIR_MODULE_EVENT and BACKEND_COMPILE_EVENT
LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"


@contextlib.contextmanager
def compiles():
    """Yields the list of the functions lowered or compiled inside the block, filled as they are."""
    compiled: list[str] = []

    def listener(event, duration, **kwargs):
        if event == LOWER:
            compiled.append(str(kwargs.get("fun_name", "?")))
        elif event == BACKEND_COMPILE:
            compiled.append(f"{kwargs.get('fun_name', '?')} (backend)")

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
