"""The shaped reward: file format, batched inference, and the VecEnv wrapper that applies it."""
