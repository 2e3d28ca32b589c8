"""Private helpers every layer may use: argument validation, atomic writes and JSON, BLAS threads."""
