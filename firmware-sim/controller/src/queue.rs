//! The link from the policy side: a bounded lock-free queue of messages in, buffers back.
//!
//! Small decoded chunks travel by value ([`Msg::Chunk`]). Logits and features are large, so
//! they travel as [`Frame`]s that borrow a buffer from a pool the policy side owns: the
//! controller hands every buffer back once it is done with it (decoded, refused or superseded),
//! through a second queue. Both are [`heapless::spsc`] queues: wait-free, no allocation, safe
//! to split between a policy thread (or interrupt) and the control loop. Size the return queue
//! above the pool so a buffer is never lost.
//!
//! ```
//! use actionmap_controller::{Frame, Link, Msg, Payload, QueueLink};
//! use heapless::spsc::Queue;
//! let mut pool = [[0.0f32; 4]; 2];
//! let (mut inbox, mut returns) = (Queue::<Msg<'_>, 4>::new(), Queue::<&mut [f32], 4>::new());
//! let (mut tx, rx) = inbox.split();
//! let (back, mut free) = returns.split();
//! let mut link = QueueLink::new(rx, back);
//! let [a, _b] = &mut pool;
//! let frame = Frame { seq: 1, obs_tick: 0, payload: Payload::Logits, data: a };
//! assert!(tx.enqueue(Msg::Frame(frame)).is_ok());
//! let Some(Msg::Frame(f)) = link.recv() else { unreachable!() };
//! link.release(f.data);
//! assert_eq!(free.dequeue().map(|b| b.len()), Some(4));
//! ```

use heapless::spsc::{Consumer, Producer};

use crate::chunk::Chunk;

/// What a frame's data holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Payload {
    /// The head's logits, `[T, trans] ++ [T, rot] ++ [T, grip]` (the forward pass's outputs).
    Logits,
    /// The head's input features (`HeadSpec::feature_len` values).
    Features,
}

/// Logits or features for one chunk, in a buffer borrowed from the policy side's pool.
#[derive(Debug, PartialEq)]
pub struct Frame<'f> {
    /// Sequence number of the chunk it becomes.
    pub seq: u32,
    /// Control tick of the observation.
    pub obs_tick: u64,
    /// What `data` holds.
    pub payload: Payload,
    /// The values.
    pub data: &'f mut [f32],
}

/// One message from the policy side.
// No allocator to box a chunk into: a message is about 1 KiB in the queue's static storage.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, PartialEq)]
pub enum Msg<'f> {
    /// An already decoded chunk.
    Chunk(Chunk),
    /// Logits or features to decode.
    Frame(Frame<'f>),
}

/// Where the controller receives messages and returns buffers.
pub trait Link<'f> {
    /// The next message, if any (never blocks).
    fn recv(&mut self) -> Option<Msg<'f>>;
    /// Gives a frame's buffer back to the policy side.
    fn release(&mut self, buf: &'f mut [f32]);
}

/// A [`Link`] over two heapless SPSC queue ends.
pub struct QueueLink<'q, 'f> {
    inbox: Consumer<'q, Msg<'f>>,
    returns: Producer<'q, &'f mut [f32]>,
    lost: u32,
}

impl<'q, 'f> QueueLink<'q, 'f> {
    /// A link from the consumer end of the message queue and the producer end of the return
    /// queue.
    pub fn new(inbox: Consumer<'q, Msg<'f>>, returns: Producer<'q, &'f mut [f32]>) -> Self {
        QueueLink {
            inbox,
            returns,
            lost: 0,
        }
    }

    /// Buffers that could not be returned because the return queue was full.
    pub fn lost(&self) -> u32 {
        self.lost
    }
}

impl core::fmt::Debug for QueueLink<'_, '_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("QueueLink")
            .field("lost", &self.lost)
            .finish_non_exhaustive()
    }
}

impl<'f> Link<'f> for QueueLink<'_, 'f> {
    fn recv(&mut self) -> Option<Msg<'f>> {
        self.inbox.dequeue()
    }

    fn release(&mut self, buf: &'f mut [f32]) {
        if self.returns.enqueue(buf).is_err() {
            self.lost = self.lost.saturating_add(1);
        }
    }
}
