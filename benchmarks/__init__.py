"""The benchmark suite (python -m benchmarks): docs/benchmarks.md. Not part of the package."""
