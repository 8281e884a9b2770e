"""MuJoCo worlds: robot + gripper MJCF authored here, cameras, and (later) the six task scenes."""
