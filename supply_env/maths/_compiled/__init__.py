"""The numba-compiled loops behind `supply_env.maths` (private: call the maths modules)."""
