"""``depthpose._jit.compile_notice``: one line when numba compiles (a first run), none when it does not."""

from __future__ import annotations

from depthpose._jit import compile_notice, njit


def test_a_compilation_is_announced_once_and_a_compiled_kernel_not_at_all():
    @njit  # not cached: compiled on its first call here
    def double(x):
        return 2 * x

    said: list[str] = []
    with compile_notice(said.append, "compiling"):
        assert double(2) == 4  # compiles (int64)
        assert double(2.5) == 5.0  # compiles again (float64): still one line
    assert said == ["compiling"]
    with compile_notice(said.append, "compiling again"):
        assert double(3) == 6  # compiled already: nothing to say
    assert said == ["compiling"]
