//! Synthetic scans: a procedural street seen by a simulated spinning lidar and a camera.
