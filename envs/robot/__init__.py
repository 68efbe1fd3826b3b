"""The simulated Panda executor: grasps, kinematics, paths, and its C MuJoCo and MJX simulations."""
