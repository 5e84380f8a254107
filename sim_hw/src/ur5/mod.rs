pub mod kinematics;
pub mod motion;
pub mod robot;
