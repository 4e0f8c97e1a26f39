"""The JAX twin of ``Gearshift-v0`` (the ``[jax]`` extra): the model through a JAX ``Ops``
(``twin.ops``, float64), the compiled env's step and rules as pure functions over a batch
(``twin.core``: ``make_params``, ``reset``, ``step``), and gymnax's ``Environment`` interface
(``twin.gymnax``). Nothing here is imported by ``gearshift_env`` itself.

    from gearshift_env.twin import core
    params = core.make_params(randomize=True, decision_every=10)
    batch = core.reset(jax.random.key(0), params, 4096)
    batch, step = jax.jit(core.step)(batch, actions, params)
"""

from __future__ import annotations

try:
    from . import ops as _ops  # noqa: F401  (switches JAX to float64 first)
except ImportError as exc:  # pragma: no cover - the extra is missing
    raise ImportError(
        f'the JAX twin needs the [jax] extra: pip install -e ".[jax]" ({exc})'
    ) from exc
