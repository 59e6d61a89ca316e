//! ROS 2 over Zenoh without ROS: the room of everything ROS 2 (rmw_zenoh) needs — CDR, the
//! message types the pipeline reads and writes, keys, attachments, liveliness tokens and type
//! hashes, and what body-tracking drivers publish. Pure: no I/O, testable without Zenoh; the
//! capture and output stages use it over the bus they already have.

pub mod cdr;
pub mod drivers;
pub mod msgs;
pub mod rmw;
