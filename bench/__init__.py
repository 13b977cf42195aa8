"""The benchmarks, run as modules from the project root: `python -m bench.bench_shaping --maze medium`.

Each `bench_*.py` is one benchmark and imports no other; what two of them share lives in
`bench.lib`: the cache of datasets, encoders and PPO runs (`lib.cache`), the figures read off a
learning curve (`lib.curves`) and the reward models they train with (`lib.rewards`).
"""
