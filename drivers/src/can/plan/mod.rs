//! What the master is told to do before it touches the bus: the backend's configuration
//! and its validation, the cycle layouts, and the bus time a layout costs. Pure: a
//! configuration is checked here, not discovered on the bus.
//!
//! | module | what |
//! |---|---|
//! | [`config`] | `CanBusConfig` (the Dual-V defaults) and its validation into a `PdoLayout` |
//! | [`cycle`] | cycle layouts (per-node, broadcast-torque with dummy mapping, CiA 301 §7.4.7.1) and the controlword schedule |
//! | [`defaults`] | every Dual-V default of the backend, once, named after its `[can]` key |
//! | [`error`] | `CanConfigError`: a `[can]` value out of range, naming the key and the allowed range |
//! | [`busload`] | bus time per cycle and load at a rate, for both layouts (ISO 11898-1 frame lengths) |

pub mod busload;
pub mod config;
pub mod cycle;
pub mod defaults;
pub mod error;
