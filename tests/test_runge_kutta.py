"""The shared pieces of the project's Runge-Kutta loops (paradyn_jax.runge_kutta): the end
clip floor by integer arithmetic on the bits equals END_CLIP_ULP steps of nextafter, and the
dense-output saving writes every reached save time once."""

import jax.numpy as jnp
import numpy as np
import pytest

from paradyn_jax.runge_kutta import END_CLIP_ULP, end_clip_floor, save_dense


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_end_clip_floor_equals_repeated_nextafter(dtype):
    tiny = np.finfo(dtype).smallest_subnormal
    values = [0.0, -0.0, tiny, 3 * tiny, 150 * tiny, 1e-30, 1.0, 6.07, 60.0, -1.0, -60.0,
              1e30]
    for v in np.asarray(values, dtype):
        want = v
        for _ in range(END_CLIP_ULP):
            want = np.nextafter(want, dtype(-np.inf))
        got = np.asarray(end_clip_floor(jnp.asarray(v)))
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes(), (v, got, want)


class _Line:
    """A dense output y(t) = 2 t + 1 (one column)."""

    def evaluate(self, t):
        return jnp.stack([2 * t + 1])


def test_save_dense_writes_the_reached_times_once():
    ts = jnp.linspace(0.0, 1.0, 11)
    saved = jnp.full((11, 1), jnp.nan)
    i, saved = save_dense(jnp.asarray(True), _Line(), ts, 0.35, 0, saved)
    assert int(i) == 4                                   # 0, 0.1, 0.2, 0.3
    # A rejected step writes nothing; the next kept step goes on from index 4.
    i, saved = save_dense(jnp.asarray(False), _Line(), ts, 1.0, i, saved)
    assert int(i) == 4
    i, saved = save_dense(jnp.asarray(True), _Line(), ts, 1.0, i, saved)
    assert int(i) == 11
    np.testing.assert_allclose(np.asarray(saved[:, 0]), 2 * np.asarray(ts) + 1, rtol=1e-6)
