//! ROS 2: the message encoding shared by the recorder (`sim`) and the
//! loader, and drive on a live ROS 2 graph over DDS (`dds`).

pub mod cdr;
pub mod dds;
pub mod msgs;
