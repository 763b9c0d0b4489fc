"""Control: MPC, IK, grip force, trajectory smoothing, planning, safety, supervision."""
