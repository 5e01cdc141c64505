//! reach-shared: the core of reach.
//!
//! The arm model and its integrator ([`arm`]), the teacher law ([`teacher`]), the RBF network
//! with its EBP update ([`rbf`]), the controller logic ([`control`]) and the message types
//! ([`msg`]) build without std (`--no-default-features`, with `alloc`). The file formats
//! ([`scenario`], [`log`], [`model`]) and the simulation runner ([`runner`], [`sim`]) need std.
#![cfg_attr(not(feature = "std"), no_std)]

extern crate alloc;

pub mod arm;
pub mod control;
pub mod hold;
pub mod math;
pub mod msg;
pub mod rbf;
pub mod slotine;
pub mod teacher;

#[cfg(feature = "std")]
pub mod log;
#[cfg(feature = "std")]
pub mod model;
#[cfg(feature = "std")]
pub mod runner;
#[cfg(feature = "std")]
pub mod scenario;
#[cfg(feature = "std")]
pub mod sim;

pub use glam;
