//! The 1 kHz loop: the controller, the plant and the policy, on a real or a mock clock.
//!
//! Real time: the control loop sleeps to absolute deadlines (`start + k ms`, the last
//! `spin` microseconds busy-waiting) while a policy thread produces chunks at the policy rate
//! against its own absolute deadlines; an overrun is counted as a deadline miss and the
//! periods it covers are skipped, not caught up (ros2_control), the plant holding the last
//! setpoint through them. Mock clock: one thread, the policy is called at its ticks and its
//! output delivered a fixed latency later, so the same inputs give the same trajectory, bit for
//! bit.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Barrier;
use std::time::{Duration, Instant};

use actionmap_controller::{Config, Controller, Event, Frame, Link, Msg, Output, QueueLink, AXES};
use actionmap_core::Head;
use actionmap_host::kernels::Dispatch;
use heapless::spsc::{Consumer, Producer, Queue};

use crate::alloc_count::{allocations, thread_allocations};
use crate::plant::Plant;
use crate::realtime::{self, Scheduling};
use crate::sim_policy::{Input, SimPolicy};

/// Frame buffers in the pool.
const POOL: usize = 3;
/// Trajectory samples are kept every this many ticks.
pub const SAMPLE_EVERY: u64 = 10;
/// Most safety events kept (more are counted).
pub const MAX_EVENT_LOG: usize = 1 << 16;

/// How the loop is timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Wall clock, absolute deadlines, a policy thread.
    RealTime {
        /// Busy-wait this long before each deadline.
        spin: Duration,
        /// Run the control thread at this `SCHED_FIFO` priority on a CPU of its own, the
        /// process's memory locked ([`crate::realtime`]); `None`: the normal scheduler.
        fifo_priority: Option<u8>,
        /// A tick starts no decode unit after this long ([`Controller::tick_until`]); `None`:
        /// the pace's units whatever they cost.
        tick_budget: Option<Duration>,
    },
    /// Tick counter, policy inline, output delivered `latency` ticks after the observation.
    Mock {
        /// Ticks from observation to delivery.
        latency: u64,
    },
}

/// Policy faults to exercise the safety functions.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Faults {
    /// The policy sends nothing during `[from, to)` ticks.
    pub stall: Option<(u64, u64)>,
    /// Every this many frames one value is NaN (0: never).
    pub corrupt_every: u32,
    /// Every this many frames the heatmaps are flattened (0: never).
    pub flatten_every: u32,
}

/// Settings of a run.
#[derive(Debug, Clone, Copy)]
pub struct Setup {
    /// Control ticks (periods) to run.
    pub ticks: u64,
    /// Policy rate.
    pub policy_hz: f32,
    /// What the policy sends.
    pub input: Input,
    /// Timing.
    pub clock: Clock,
    /// Faults.
    pub faults: Faults,
    /// Controller settings.
    pub config: Config,
    /// The controller's full-grid kernels: this CPU's, or the core's portable ones (the
    /// MCU's); both give the same trajectory, bit for bit.
    pub kernels: Dispatch,
}

/// One kept trajectory sample.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Sample {
    /// Tick.
    pub tick: u64,
    /// Setpoint, `x y z`.
    pub setpoint: [f32; 3],
    /// Plant pose, `x y z`.
    pub plant: [f32; 3],
    /// Commanded gripper value.
    pub gripper: f32,
    /// Plant gripper.
    pub plant_gripper: f32,
}

/// What a run measured.
#[derive(Debug, Clone)]
pub struct Record {
    /// Ticks executed.
    pub ticks: u64,
    /// Periods covered (ticks plus skipped ones).
    pub periods: u64,
    /// Ticks that finished after their period.
    pub deadline_misses: u64,
    /// Periods skipped after overruns.
    pub skipped_periods: u64,
    /// Controller compute time per tick, ns.
    pub tick_ns: Vec<u32>,
    /// Decode units run per tick.
    pub tick_units: Vec<u8>,
    /// Every accepted chunk: the tick it was accepted in, its sequence number and its age
    /// then (ticks since its observation; `None` when the gate dropped it in that tick).
    pub accepted: Vec<(u64, u32, Option<u64>)>,
    /// Wake-up lateness per tick, ns (real time only).
    pub wake_late_ns: Vec<u32>,
    /// Allocations by the loop's threads (control and policy) between its start and end.
    pub allocations_in_loop: u64,
    /// Allocations by the whole process in that time.
    pub allocations_process: u64,
    /// Allocations before the loop.
    pub allocations_startup: u64,
    /// Trajectory, every [`SAMPLE_EVERY`] ticks.
    pub samples: Vec<Sample>,
    /// Safety events with their ticks.
    pub events: Vec<(u64, Event)>,
    /// Events beyond [`MAX_EVENT_LOG`].
    pub events_dropped: u64,
    /// Plant-to-setpoint distance, translation: sum, sum of squares, max.
    pub track: (f64, f64, f64),
    /// FNV-1a over every tick's setpoint and gripper bits.
    pub hash: u64,
    /// Frames and chunks the policy sent.
    pub policy_sent: u64,
    /// Frames the policy could not send (no free buffer, queue full).
    pub policy_dropped: u64,
    /// The controller's counters.
    pub stats: actionmap_controller::Stats,
    /// How the real-time loop's threads were scheduled (`None` for the mock clock).
    pub scheduling: Option<Scheduling>,
}

/// Per-tick bookkeeping, preallocated so the loop does not allocate.
struct Recorder {
    rec: Record,
}

impl Recorder {
    fn new(ticks: u64) -> Recorder {
        let n = ticks as usize;
        Recorder {
            rec: Record {
                ticks: 0,
                periods: 0,
                deadline_misses: 0,
                skipped_periods: 0,
                tick_ns: Vec::with_capacity(n),
                tick_units: Vec::with_capacity(n),
                accepted: Vec::with_capacity(n),
                wake_late_ns: Vec::with_capacity(n),
                allocations_in_loop: 0,
                allocations_process: 0,
                allocations_startup: 0,
                samples: Vec::with_capacity(n / SAMPLE_EVERY as usize + 1),
                events: Vec::with_capacity(MAX_EVENT_LOG),
                events_dropped: 0,
                track: (0.0, 0.0, 0.0),
                hash: 0xcbf2_9ce4_8422_2325,
                policy_sent: 0,
                policy_dropped: 0,
                stats: Default::default(),
                scheduling: None,
            },
        }
    }

    fn record(&mut self, o: &Output, plant: &Plant, tick_ns: u32, units: u64, obs: Option<u64>) {
        let r = &mut self.rec;
        r.ticks += 1;
        if r.tick_ns.len() < r.tick_ns.capacity() {
            r.tick_ns.push(tick_ns);
            r.tick_units.push(u8::try_from(units).unwrap_or(u8::MAX));
        }
        if let Some(seq) = o.accepted {
            if r.accepted.len() < r.accepted.capacity() {
                r.accepted.push((o.tick, seq, obs.map(|t| o.tick - t)));
            }
        }
        for e in &o.events {
            if r.events.len() < r.events.capacity() {
                r.events.push((o.tick, *e));
            } else {
                r.events_dropped += 1;
            }
        }
        for v in o.setpoint.iter().chain(std::iter::once(&o.gripper)) {
            for b in v.to_bits().to_le_bytes() {
                r.hash = (r.hash ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
            }
        }
        let d = (0..3)
            .map(|i| f64::from(o.setpoint[i] - plant.pose[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        r.track.0 += d;
        r.track.1 += d * d;
        r.track.2 = r.track.2.max(d);
        if o.tick % SAMPLE_EVERY == 0 && r.samples.len() < r.samples.capacity() {
            r.samples.push(Sample {
                tick: o.tick,
                setpoint: [o.setpoint[0], o.setpoint[1], o.setpoint[2]],
                plant: [plant.pose[0], plant.pose[1], plant.pose[2]],
                gripper: o.gripper,
                plant_gripper: plant.gripper,
            });
        }
    }
}

/// The plant's pose as seen by the policy thread (per-axis atomics; a torn read across axes
/// is one tick of skew, harmless for a 10 Hz policy).
struct Shared {
    tick: AtomicU64,
    pose: [AtomicU32; 3],
    stop: AtomicBool,
}

impl Shared {
    fn publish(&self, tick: u64, pose: &[f32; AXES]) {
        for (a, p) in self.pose.iter().zip(pose) {
            a.store(p.to_bits(), Ordering::Relaxed);
        }
        self.tick.store(tick, Ordering::Release);
    }

    fn read(&self) -> (u64, [f32; AXES]) {
        let tick = self.tick.load(Ordering::Acquire);
        let mut pose = [0.0; AXES];
        for (p, a) in pose.iter_mut().zip(&self.pose) {
            *p = f32::from_bits(a.load(Ordering::Relaxed));
        }
        (tick, pose)
    }
}

/// The policy's send side: its queue ends and counters.
struct Sender<'q, 'f> {
    tx: Producer<'q, Msg<'f>>,
    free: Consumer<'q, &'f mut [f32]>,
    spare: heapless::Vec<&'f mut [f32], POOL>,
    seq: u32,
    sent: u64,
    dropped: u64,
}

impl<'f> Sender<'_, 'f> {
    /// Computes the message for the observation at `tick`; a failing policy (or one without a
    /// free buffer) makes none, and the controller's watchdog deals with it.
    fn make(
        &mut self,
        policy: &mut SimPolicy<'_>,
        input: Input,
        tick: u64,
        pose: &[f32; AXES],
    ) -> Option<Msg<'f>> {
        while let Some(b) = self.free.dequeue() {
            if self.spare.push(b).is_err() {
                self.dropped += 1;
            }
        }
        self.seq += 1;
        if input == Input::Decoded {
            return match policy.decoded(self.seq, tick, pose) {
                Ok(c) => Some(Msg::Chunk(c)),
                Err(_) => {
                    self.dropped += 1;
                    None
                }
            };
        }
        let Some(buf) = self.spare.pop() else {
            self.dropped += 1;
            return None;
        };
        match policy.fill(tick, pose, input, buf) {
            Ok(payload) => Some(Msg::Frame(Frame {
                seq: self.seq,
                obs_tick: tick,
                payload,
                data: buf,
            })),
            Err(_) => {
                let _ = self.spare.push(buf);
                self.dropped += 1;
                None
            }
        }
    }

    /// Sends `msg`; a full queue drops it (its buffer goes back to the pool).
    fn deliver(&mut self, msg: Msg<'f>) {
        match self.tx.enqueue(msg) {
            Ok(()) => self.sent += 1,
            Err(Msg::Frame(f)) => {
                let _ = self.spare.push(f.data);
                self.dropped += 1;
            }
            Err(Msg::Chunk(_)) => self.dropped += 1,
        }
    }
}

fn stalled(faults: &Faults, tick: u64) -> bool {
    faults.stall.is_some_and(|(a, b)| (a..b).contains(&tick))
}

fn wait_until(deadline: Instant, spin: Duration) {
    let now = Instant::now();
    if let Some(d) = deadline.checked_duration_since(now + spin) {
        std::thread::sleep(d);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

fn ns(d: Duration) -> u32 {
    u32::try_from(d.as_nanos()).unwrap_or(u32::MAX)
}

/// One tick at `now`: the controller's (timed, its decode units stopped after `budget`), the
/// plant stepped to its setpoint, the tick recorded.
fn tick<'f, L: Link<'f>>(
    ctl: &mut Controller<'_, 'f, 16, 256, Dispatch>,
    link: &mut L,
    plant: &mut Plant,
    rec: &mut Recorder,
    now: u64,
    budget: Option<Duration>,
) -> Output {
    let units = ctl.stats().decode_units;
    let t0 = Instant::now();
    let o = match budget {
        Some(b) => ctl.tick_until(now, link, || t0.elapsed() >= b),
        None => ctl.tick(now, link),
    };
    let dt = ns(t0.elapsed());
    plant.step(&o.setpoint, o.gripper);
    let units = ctl.stats().decode_units - units;
    rec.record(&o, plant, dt, units, ctl.plan_chunk().map(|c| c.obs_tick));
    o
}

/// Runs the loop. `head` is given for features input (the controller runs its forward pass).
pub fn run(
    setup: &Setup,
    mut policy: SimPolicy<'_>,
    head: Option<Head<'_>>,
) -> Result<Record, actionmap_controller::Error> {
    let spec = policy.spec().clone();
    let with_head = head.is_some() && setup.input == Input::Features;
    let mut work = vec![0.0f32; actionmap_controller::work_len(&spec, with_head)];
    let start_pose = [0.0; AXES];
    let head = head.filter(|_| with_head);
    let mut ctl: Controller<'_, '_, 16, 256, Dispatch> = Controller::with_kernels(
        setup.config,
        spec.clone(),
        head,
        &mut work,
        start_pose,
        setup.kernels,
    )?;
    policy.corrupt_every = setup.faults.corrupt_every;
    policy.flatten_every = setup.faults.flatten_every;
    let frame_len = policy.frame_len(setup.input);
    let mut pool: Vec<Vec<f32>> = (0..POOL).map(|_| vec![0.0; frame_len]).collect();
    let mut inbox = Queue::<Msg<'_>, 4>::new();
    let mut returns = Queue::<&mut [f32], 8>::new();
    let (tx, rx) = inbox.split();
    let (back, free) = returns.split();
    let mut link = QueueLink::new(rx, back);
    let mut sender = Sender {
        tx,
        free,
        spare: pool.iter_mut().map(Vec::as_mut_slice).collect(),
        seq: 0,
        sent: 0,
        dropped: 0,
    };
    let hz = setup.config.tick_hz;
    let mut plant = Plant::new(start_pose, spec.gripper.open, 0.02, 0.05, hz);
    let mut rec = Recorder::new(setup.ticks);
    let policy_period = (f64::from(hz) / f64::from(setup.policy_hz))
        .round()
        .max(1.0) as u64;
    match setup.clock {
        Clock::Mock { latency } => {
            let mut pending: Option<(u64, Msg<'_>)> = None;
            rec.rec.allocations_startup = allocations();
            let (a0, t0) = (allocations(), thread_allocations());
            for now in 0..setup.ticks {
                if now % policy_period == 0 && !stalled(&setup.faults, now) {
                    // An output still pending when the next observation is due goes out now.
                    if let Some((_, msg)) = pending.take() {
                        sender.deliver(msg);
                    }
                    let pose = plant.pose;
                    pending = sender
                        .make(&mut policy, setup.input, now, &pose)
                        .map(|m| (now + latency, m));
                }
                if pending.as_ref().is_some_and(|(at, _)| *at <= now) {
                    if let Some((_, msg)) = pending.take() {
                        sender.deliver(msg);
                    }
                }
                tick(&mut ctl, &mut link, &mut plant, &mut rec, now, None);
            }
            rec.rec.allocations_process = allocations() - a0;
            rec.rec.allocations_in_loop = thread_allocations() - t0;
            rec.rec.periods = setup.ticks;
        }
        Clock::RealTime {
            spin,
            fifo_priority,
            tick_budget,
        } => {
            let shared = Shared {
                tick: AtomicU64::new(0),
                pose: Default::default(),
                stop: AtomicBool::new(false),
            };
            shared.publish(0, &plant.pose);
            let barrier = Barrier::new(2);
            let period = Duration::from_secs_f64(1.0 / f64::from(hz));
            let policy_dt = period * policy_period as u32;
            let faults = setup.faults;
            let input = setup.input;
            let mut sched = Scheduling::default();
            let cpus = fifo_priority.map(|_| realtime::split_cpus());
            if fifo_priority.is_some() {
                realtime::lock_memory(&mut sched);
            }
            let start = Instant::now() + Duration::from_millis(20);
            let (control, policy, pinned) = std::thread::scope(|s| {
                let (shared, barrier) = (&shared, &barrier);
                let policy = &mut policy;
                let sender = &mut sender;
                let rest = match &cpus {
                    Some(Ok((_, rest))) => Some(rest.as_slice()),
                    _ => None,
                };
                let policy_thread = s.spawn(move || {
                    let pinned = rest.map(realtime::enter_policy);
                    barrier.wait();
                    let a0 = thread_allocations();
                    let mut k = 0u32;
                    while !shared.stop.load(Ordering::Relaxed) {
                        wait_until(start + policy_dt * k, Duration::ZERO);
                        k += 1;
                        let (tick, pose) = shared.read();
                        if !stalled(&faults, tick) {
                            if let Some(msg) = sender.make(policy, input, tick, &pose) {
                                sender.deliver(msg);
                            }
                        }
                    }
                    (thread_allocations() - a0, pinned.unwrap_or_default())
                });
                // The loop has a thread of its own, so that its scheduling ends with it.
                let sched = &mut sched;
                let control = s.spawn(|| {
                    if let (Some(p), Some(cpus)) = (fifo_priority, &cpus) {
                        let cpu = cpus.as_ref().map(|c| c.0).map_err(String::as_str);
                        realtime::enter_control(p, cpu, sched);
                    }
                    barrier.wait();
                    rec.rec.allocations_startup = allocations();
                    let (a0, t0) = (allocations(), thread_allocations());
                    let mut k = 0u64;
                    while k < setup.ticks {
                        let deadline = start + period * k as u32;
                        wait_until(deadline, spin);
                        let late = Instant::now().saturating_duration_since(deadline);
                        shared.publish(k, &plant.pose);
                        let o = tick(&mut ctl, &mut link, &mut plant, &mut rec, k, tick_budget);
                        if rec.rec.wake_late_ns.len() < rec.rec.wake_late_ns.capacity() {
                            rec.rec.wake_late_ns.push(ns(late));
                        }
                        let done = Instant::now().saturating_duration_since(start);
                        let reached = (done.as_nanos() / period.as_nanos()) as u64;
                        if reached > k {
                            // Finished after its period: a miss; skip the periods it overran.
                            rec.rec.deadline_misses += 1;
                            let skip = reached - k;
                            rec.rec.skipped_periods += skip;
                            for _ in 0..skip {
                                plant.step(&o.setpoint, o.gripper);
                            }
                            k = reached + 1;
                        } else {
                            k += 1;
                        }
                    }
                    let control = thread_allocations() - t0;
                    rec.rec.allocations_process = allocations() - a0;
                    rec.rec.periods = k;
                    control
                });
                // A panicked thread counts as allocating: the loop's claim is not shown.
                let control = control.join().unwrap_or(u64::MAX);
                shared.stop.store(true, Ordering::Relaxed);
                let (policy, pinned) = policy_thread.join().unwrap_or((u64::MAX, Vec::new()));
                (control, policy, pinned)
            });
            rec.rec.allocations_in_loop = control.saturating_add(policy);
            sched.policy_cpus = pinned;
            realtime::unlock_memory(&sched);
            rec.rec.scheduling = fifo_priority.map(|_| sched);
        }
    }
    rec.rec.policy_sent = sender.sent;
    rec.rec.policy_dropped = sender.dropped;
    rec.rec.stats = *ctl.stats();
    Ok(rec.rec)
}
