"""Rigid-body math shared by the readers, the pose and the writers: quaternions, forward
kinematics, local rotations from joint positions. Private: public names are re-exported
by :mod:`crowdsync.pose`."""
