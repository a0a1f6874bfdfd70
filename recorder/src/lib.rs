//! armrl's recorder: a run's MCAP recording, which opens in Foxglove. [`service`] is the
//! recorder role (`armrl role recorder`): it takes the recorded actor's frames, the episodes
//! and the learner's statistics from the run's services and writes them from a thread of
//! its own, at idle priority, spooling to disk when the writer falls behind. [`mcap`] is the
//! writer itself (the channels, schemas and the Foxglove layout's topics), which `armrl eval`
//! records its episodes with too. [`live`] serves the same channels, as they are written,
//! over the Foxglove WebSocket protocol (`armrl train --live`, `armrl eval --live`).

pub mod live;
pub mod mcap;
pub mod recover;
pub mod service;
