"""The simulated scope: pybullet facade, scope chain and its configuration, kinematics, scenes,
tissue contact (SDF and mesh paths) and the ground truth read out of a step."""
