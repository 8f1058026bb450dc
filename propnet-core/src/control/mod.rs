//! Model-based control with a learned model (Algorithm 1 of the paper), in static memory:
//! shooting over a horizon with Adam on the controls ([`Planner`]), receding-horizon MPC
//! with a warm start, and online estimation of attributes ([`adapt_attributes`]); for the
//! partial-observation model, shooting in its latent space ([`LatentPlanner`]); for a long
//! rollout without controls (a cradle released from rest), its gradient with respect to the
//! initial state in memory of a few checkpoints ([`CheckpointedRollout`]).
//!
//! Gradients come from the engine's vector-Jacobian products, which recompute each step's
//! activations: a plan of horizon `T` keeps only the `T` predicted states, so the memory is
//! fixed at compile time by `N`, `R` and `T` and never grows as `T` times activations.

mod adam;
mod adapt;
mod checkpoint;
mod latent;
mod objective;
mod shooting;

pub use adam::Adam;
pub use adapt::{adapt_attribute_scale, adapt_attributes, AdaptReport};
pub use checkpoint::CheckpointedRollout;
pub use latent::{Integral, LatentPlanConfig, LatentPlanner};
pub use objective::{GoalL2, Objective, Relations, TargetHeight};
pub use shooting::{PlanConfig, PlanReport, Planner};
