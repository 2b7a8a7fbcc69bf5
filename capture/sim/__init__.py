"""A simulated DAVIS346C: procedural scenes, handheld trajectories, frames and colour events."""
