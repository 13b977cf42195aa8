"""What the benchmarks share: `cache` (datasets, encoders and PPO runs, keyed by their configuration),
`curves` (figures of a learning curve), `markdown` (the reports' tables), `rewards` (the reward
models the benchmarks train with) and `stalls` (where a policy's rollouts end)."""
