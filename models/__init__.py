"""Robot and object models: the Panda in Pinocchio and MuJoCo, its limits, the object catalog."""
