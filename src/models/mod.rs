//! Model architectures built from the generic layers of [`crate::nn`], one module per architecture
//! holding its configuration, its modules and its weight names (the layout of its checkpoints):
//! [`trellis`] (TRELLIS transformer blocks, adaLN, position and timestep embeddings) and [`gpt_bench`]
//! (the small GPT of `rigel bench train-step`).

pub mod gpt_bench;
pub mod skin_decoder;
pub mod trellis;
