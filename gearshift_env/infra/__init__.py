"""What every layer of the project leans on, below the environment: the checked store of cache
and result files (``files``), the code keys of cached results (``codekey``), compiled C and its
cache (``codegen``), sweeps of independent units on Ray (``sweep``), and the machine a number
was measured on (``machine``)."""
