//! The typed, validated configuration of one dualv robot.
