"""The backend-agnostic powertrain model: pure functions of (state, controls, params, ops)."""
