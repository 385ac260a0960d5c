"""What numba compiles now: the watchdog lets a stage that compiles be (depthpose.services.kernels)."""

from __future__ import annotations

import logging

import numba
from numba.core import event

from depthpose.services.kernels import compiling


def test_a_kernel_compiling_is_named_while_it_compiles_and_logged(caplog):
    seen = []

    class Probe(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            seen.append(compiling())

        def on_end(self, ev: event.Event) -> None:
            pass

    @numba.njit  # not cached: compiled here
    def kernel_of_the_test(x):
        return x + 1

    assert compiling() is None
    with caplog.at_level(logging.INFO, "depthpose.services.kernels"), event.install_listener("numba:compile", Probe()):
        assert kernel_of_the_test(1) == 2
    assert seen and seen[0].startswith("numba compiling ") and "kernel_of_the_test" in seen[0]
    assert compiling() is None  # done
    assert "compiling the numba kernel " in caplog.text and "kernel_of_the_test" in caplog.text
