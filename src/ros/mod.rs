//! ROS 2 message encoding shared by the recorder (`sim`) and the loader.

pub mod cdr;
pub mod msgs;
