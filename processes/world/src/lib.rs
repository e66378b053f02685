//! The simulated cell: a two-finger underactuated hand (Yale OpenHand T42-like), one food
//! object, an arm, a camera scene and tactile forces, on a virtual clock (DESIGN §6).
//!
//! The world process (`deftgrip-world`, [`main.rs`](../src/main.rs)) steps this library at the
//! physics rate, paced to CLOCK_MONOTONIC; it consumes `world/hand_drive` ([`GripCommand`]) and
//! `world/arm_drive` ([`ArmCommand`]) from the sim backends of the actuator and arm, and
//! publishes `world/truth` ([`WorldTruth`]), `world/scene` ([`SceneState`]), `world/tactile`
//! ([`TactileSample`](shm_types::TactileSample)) at up to 1 kHz, and `world/hand_state`
//! ([`ActuatorState`]) and `world/arm_state` ([`ArmState`]) every step. Tests and `trials`
//! drive the same [`World`] in-process, lock-stepped.
//!
//! # API
//!
//! - [`objects::builtin`] / [`objects::load`] → `Vec<`[`ObjectSpec`]`>`: paper 000 Table I's
//!   twelve foods and paper 001's Styrofoam cup, rigid ball, irregular object with tabs and
//!   granola square; user files get errors with file, line, key and accepted values.
//! - [`WorldConfig`]: seed, physics rate (≥ 1 kHz), `tactels` = n in total (half on each finger
//!   pad: 2 is paper 001's hand 1, 16 its hand 2), wet pads, camera, arm trajectory (paper 000
//!   Fig. 13), disturbances, grasp pose error (paper 002), noise levels. Every field defaults.
//! - [`World::new`]`(&cfg, &spec)`; [`World::apply_grip`] (Close at a speed with a force limit,
//!   Force target, Hold, Stop, Open, ReleasePower; `force_n` is per finger);
//!   [`World::apply_arm`] (Run from a segment, Freeze, Resume, MoveTo, Retreat);
//!   [`World::advance`]`(dt_ns)` (substeps at `physics_hz`); [`World::now_ns`];
//!   [`World::truth`], [`World::hand_state`], [`World::arm_state`], [`World::tactile`],
//!   [`World::scene`]; [`World::pull`] (paper 001 experiment 1a); [`World::set_wet`].
//! - [`render::render`]`(&scene, buf, width, height, stride, format)` draws the camera image
//!   into a caller's buffer without allocating.
//! - [`baseline`]: constant-force grasp policies and the per-object ok/crushed/dropped table.
//!
//! # Physics in one paragraph
//!
//! The servo is a position loop with compliance and a current (force) limit; the tendon
//! couples the proximal and the passive distal joint ([`hand`]). The pad force follows from
//! penetration × the series stiffness of pad and object. After contact the distal joint turns
//! and the fingertips rise, dragging the object up (paper 000 Fig. 6, IfG2). Coulomb friction
//! μ·(F_left + F_right) holds the object against gravity, the arm's inertial load and any pull;
//! beyond it the object slides (kinetic friction 0.8 μ) and is dropped when it slides off the
//! pads. An off-centre load turns it about the grasp axis against torsional friction. Soft
//! objects are damaged at a compressive strain, brittle ones crushed at a break force. All of
//! it is reported as ground truth ([`WorldTruth`]).

#![forbid(unsafe_code)]

pub mod arm;
pub mod baseline;
pub mod config;
pub mod hand;
pub mod objects;
pub mod params;
pub mod process;
pub mod render;
pub mod rng;
mod world;

pub use config::WorldConfig;
pub use objects::ObjectSpec;
pub use world::*;

#[doc(no_inline)]
pub use shm_types::{ActuatorState, ArmCommand, ArmState, GripCommand, SceneState, WorldTruth};
