//! Kinematics, manipulability and control laws for manipulability-matched teleoperation.
