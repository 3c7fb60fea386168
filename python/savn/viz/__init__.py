"""Pictures: top-down scenes and trajectories, audio fields, views, sounds."""
