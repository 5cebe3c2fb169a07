#![doc = include_str!("../../README.md")]
#![no_std]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod aligned;
pub mod coherence;
pub mod confidence;
pub mod decode;
pub mod error;
pub mod format;
pub mod grid;
pub mod gripper;
pub mod head;
pub mod kernels;
pub mod layout;
pub mod logits;
pub mod loss;
pub mod math;
pub mod mean;
pub mod mode;
pub mod nn;
pub mod norm;
pub mod slot_pass;
pub mod spec;
pub mod synth;
pub mod target;
pub mod topk;

pub use aligned::Aligned;
pub use coherence::{Anchor, Carry, ChainParams, ChunkModes, SlotModes};
pub use confidence::{Confidence, ConfidencePass};
pub use decode::{Decoder, ABLATION};
pub use error::{Error, Result};
pub use grid::{Axis, FixedGrid, Grid3, Heatmap};
pub use gripper::{Gripper, GripperMap};
pub use head::Head;
pub use layout::ActionLayout;
pub use logits::{ChunkLogits, LogitsMut, SlotLogits};
pub use mode::{Mode, ModeParams, Modes};
pub use norm::AxisNorm;
pub use slot_pass::SlotPass;
pub use spec::{
    Action, HeadKind, HeadSpec, HeadSpecBuilder, InputMode, SlotConfidence, SlotTarget,
};
pub use target::Blob;
pub use topk::TopK;
