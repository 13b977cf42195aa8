"""What the benchmarks share: `cache` (datasets, encoders and PPO runs, keyed by their configuration),
`curves` (figures of a learning curve) and `rewards` (the reward models the benchmarks train with)."""
