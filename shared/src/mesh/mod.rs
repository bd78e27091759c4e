//! Surface generation from a lidar sweep (the paper's §3.1).
