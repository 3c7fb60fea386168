//! One environment: reset from an episode, step, reward, termination and metrics.
