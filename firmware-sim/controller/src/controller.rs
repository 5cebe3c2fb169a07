//! The controller: one call per control tick, constant work plus a fixed decode budget.
//!
//! See the crate documentation for the order of a tick. What the controller guarantees, for
//! any sequence of messages (NaN, huge, stale, out of order, missing, malformed):
//!
//! - the setpoint stays inside the workspace box, its velocity within `max_vel` and its change
//!   of velocity within `max_acc` per tick, on every axis ([`crate::limits`]);
//! - a refused input never disturbs the plan in force; it is reported as an [`Event`];
//! - no allocation, no panic, at most [`MAX_RECV`] messages and
//!   [`Config::units_per_tick`] decode units per tick (fewer with [`Pace::Spread`] or a clock
//!   out of time).

use actionmap_core::kernels::{Kernels, Portable};
use actionmap_core::spec::HeadKind;
use actionmap_core::{Anchor, Carry, ChunkModes, Decoder, Head, HeadSpec, TopK};

use crate::chunk::{Chunk, Step, AXES, MAX_STEPS};
use crate::config::{Config, Pace};
use crate::error::Error;
use crate::event::{Event, HoldReason, Reject};
use crate::gate::Verdict;
use crate::gripper::Debounce;
use crate::interp::Plan;
use crate::job::{confidence_decoder, Ctx, Job, Progress, UnitKind};
use crate::limits::{Clip, Limiter};
use crate::queue::{Link, Msg, Payload};
use crate::watchdog::Watchdog;

/// Most messages taken from the link per tick (the rest wait for the next tick).
pub const MAX_RECV: usize = 4;
/// Most events reported per tick (more are counted in [`Stats::dropped_events`]).
pub const MAX_EVENTS: usize = 8;

/// What the controller is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Following a plan.
    Tracking,
    /// Braking to (or resting at) a stop.
    Holding(HoldReason),
}

/// The result of one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Output {
    /// The tick.
    pub tick: u64,
    /// The end-effector setpoint, `x y z roll pitch yaw`.
    pub setpoint: [f32; AXES],
    /// Its velocity (units/s).
    pub velocity: [f32; AXES],
    /// The plan's reference, when tracking.
    pub reference: Option<[f32; AXES]>,
    /// The commanded gripper state.
    pub gripper_closed: bool,
    /// The commanded gripper value (the head's open / close value).
    pub gripper: f32,
    /// The mode after this tick.
    pub mode: Mode,
    /// Which limits were active.
    pub clip: Clip,
    /// The sequence number of a chunk accepted in this tick.
    pub accepted: Option<u32>,
    /// This tick's safety events.
    pub events: heapless::Vec<Event, MAX_EVENTS>,
}

/// Counters since start-up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Ticks run.
    pub ticks: u64,
    /// Chunks accepted.
    pub accepted: u64,
    /// Chunks and frames refused.
    pub rejected: u64,
    /// Frames superseded before decoding finished.
    pub superseded: u64,
    /// Decode units run.
    pub decode_units: u64,
    /// Of those, steps of a branch's top-k decode ([`UnitKind::Decode`]).
    pub topk_units: u64,
    /// Frames decoded after their [`Pace::Spread`] ticks had passed.
    pub late_decodes: u64,
    /// Ticks whose decode units [`Controller::tick_until`]'s clock cut short of the pace's.
    pub time_cuts: u64,
    /// Holds entered.
    pub holds: u64,
    /// Steps run slower for low confidence.
    pub slowed_steps: u64,
    /// Ticks in which the velocity limit was active.
    pub velocity_clips: u64,
    /// Ticks in which the acceleration limit was active.
    pub acceleration_clips: u64,
    /// Ticks in which the box was active.
    pub bounds_clips: u64,
    /// Gripper state changes commanded.
    pub gripper_toggles: u64,
    /// Gripper requests filtered as bounces.
    pub gripper_bounces: u64,
    /// Events beyond [`MAX_EVENTS`] in a tick.
    pub dropped_events: u64,
}

/// The 1 kHz controller. `'a` borrows the head's weights and the work buffer, `'f` the policy
/// side's frame buffers; `K` and `M` size the top-k scratch ([`TopK`]); `Kr` runs the decode's
/// and the confidence's full-grid passes (the core's [`Portable`] kernels on an MCU; a host may
/// pass its CPU's, which give the same results bit for bit).
#[derive(Debug)]
pub struct Controller<'a, 'f, const K: usize = 16, const M: usize = 256, Kr = Portable> {
    cfg: Config,
    kernels: Kr,
    spec: HeadSpec,
    head: Option<Head<'a>>,
    decoder: Decoder,
    confidence: Decoder,
    topk: TopK<K, M>,
    work: &'a mut [f32],
    modes: ChunkModes,
    limiter: Limiter,
    plan: Option<Plan>,
    job: Option<Job<'f>>,
    /// The tick the job arrived in and the units it has run (weighted as the budget is).
    job_start: u64,
    job_units: u32,
    /// Units (weighted) the last decoded frame of each payload (logits, features) took; 0:
    /// none yet.
    frame_units: [u32; 2],
    watchdog: Watchdog,
    gripper: Debounce,
    mode: Mode,
    last_seq: Option<u32>,
    scale: f32,
    slowed: bool,
    clamp_reported: bool,
    stats: Stats,
}

/// What a unit of `kind` counts as in the budget of `pace`: a top-k decode unit as
/// [`Pace::Spread`]'s `decode_weight`, any other unit (or any unit of [`Pace::Fixed`]) as 1.
fn unit_weight(pace: Pace, kind: UnitKind) -> u32 {
    match (pace, kind) {
        (Pace::Spread { decode_weight, .. }, UnitKind::Decode) => u32::from(decode_weight),
        _ => 1,
    }
}

/// Where [`Controller`] keeps the unit count of a frame with `payload`.
fn payload_index(payload: Payload) -> usize {
    match payload {
        Payload::Logits => 0,
        Payload::Features => 1,
    }
}

/// Pushes `e`, counting it as dropped when the tick's list is full.
fn report(events: &mut heapless::Vec<Event, MAX_EVENTS>, stats: &mut Stats, e: Event) {
    if events.push(e).is_err() {
        stats.dropped_events += 1;
    }
}

/// The plan's step running at `tick`, normalized onto the grids: what a carrying chain keeps
/// to unless the new chunk's evidence outweighs the jump.
fn anchor_at(spec: &HeadSpec, plan: &Plan, tick: u64) -> Option<Anchor> {
    let step: &Step = plan
        .chunk()
        .steps
        .get(usize::from(plan.step_index(tick)?))?;
    let layout = &spec.layout;
    let mut action = [0.0f32; actionmap_core::layout::MAX_DIM];
    let rot = layout.rot();
    let dims = layout.trans().into_iter().chain(rot.into_iter().flatten());
    for (dim, &d) in dims.zip(&step.delta) {
        *action.get_mut(dim)? = d;
    }
    if let Some(g) = layout.grip() {
        let map = spec.gripper;
        *action.get_mut(g)? = if step.gripper == Some(true) {
            map.close
        } else {
            map.open
        };
    }
    spec.anchor(action.get(..layout.dim())?).ok()
}

/// Elements of the work buffer for `spec`: one slot's logits plus the forward pass's scratch
/// with a head, nothing without.
pub fn work_len(spec: &HeadSpec, with_head: bool) -> usize {
    if with_head {
        spec.trans_bins() + spec.rot_bins() + spec.grip_bins() + spec.scratch_len()
    } else {
        0
    }
}

impl<'a, 'f, const K: usize, const M: usize> Controller<'a, 'f, K, M> {
    /// A controller for decoded chunks and logits of `spec`, at rest at `start`, on the core's
    /// portable kernels; `work` must be empty ([`work_len`]).
    pub fn new(
        cfg: Config,
        spec: HeadSpec,
        head: Option<Head<'a>>,
        work: &'a mut [f32],
        start: [f32; AXES],
    ) -> Result<Self, Error> {
        Self::with_kernels(cfg, spec, head, work, start, Portable)
    }

    /// A controller that also runs `head`'s forward pass on features frames; `work` must hold
    /// [`work_len`]`(head.spec(), true)` elements.
    pub fn with_head(
        cfg: Config,
        head: Head<'a>,
        work: &'a mut [f32],
        start: [f32; AXES],
    ) -> Result<Self, Error> {
        let spec = head.spec().clone();
        Self::new(cfg, spec, Some(head), work, start)
    }
}

impl<'a, 'f, const K: usize, const M: usize, Kr: Kernels> Controller<'a, 'f, K, M, Kr> {
    /// [`Controller::new`] (with a head: [`Controller::with_head`]) on `kernels`.
    pub fn with_kernels(
        cfg: Config,
        spec: HeadSpec,
        head: Option<Head<'a>>,
        work: &'a mut [f32],
        start: [f32; AXES],
        kernels: Kr,
    ) -> Result<Self, Error> {
        cfg.validate()?;
        spec.validate()?;
        if spec.kind != HeadKind::Heatmap {
            return Err(Error::RegressionHead);
        }
        if let Some(h) = &head {
            if h.spec() != &spec {
                return Err(Error::Config {
                    field: "head spec (differs from the spec given)",
                    value: 0.0,
                });
            }
        }
        if spec.chunk() > MAX_STEPS {
            return Err(Error::ChunkTooLong {
                chunk: spec.chunk(),
                max: MAX_STEPS,
            });
        }
        let decoder = cfg.decoder.unwrap_or(spec.decoder);
        decoder.validate()?;
        if matches!(decoder, Decoder::Chain(c) if c.carry == Carry::Ensemble) {
            return Err(Error::Unsupported(
                "a chain decoder with :ensemble (it needs the previous chunk's logits, which \
                 the controller does not keep); use :carry",
            ));
        }
        if !decoder.selects() {
            return Err(Error::Unsupported(
                "a soft-argmax decoder (a full-grid pass the controller does not split into \
                 bounded units); use topk, mean, argmax, mode or chain",
            ));
        }
        let k = decoder.top_k();
        if k > K {
            return Err(Error::TopK { k, max: K });
        }
        let expected = work_len(&spec, head.is_some());
        if work.len() != expected {
            return Err(Error::WorkLength {
                expected,
                actual: work.len(),
            });
        }
        let limiter = Limiter::new(&cfg.limits, cfg.tick_hz, start)?;
        Ok(Controller {
            cfg,
            kernels,
            confidence: confidence_decoder(&decoder),
            decoder,
            spec,
            head,
            topk: TopK::new(),
            work,
            modes: ChunkModes::new(),
            limiter,
            plan: None,
            job: None,
            job_start: 0,
            job_units: 0,
            frame_units: [0; 2],
            watchdog: Watchdog::new(cfg.watchdog_ticks),
            gripper: Debounce::new(cfg.debounce_ticks, false),
            mode: Mode::Holding(HoldReason::Startup),
            last_seq: None,
            scale: 1.0,
            slowed: false,
            clamp_reported: false,
            stats: Stats::default(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The head's spec.
    pub fn spec(&self) -> &HeadSpec {
        &self.spec
    }

    /// The counters.
    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The chunk being executed, if any.
    pub fn plan_chunk(&self) -> Option<&Chunk> {
        self.plan.as_ref().map(Plan::chunk)
    }

    /// The setpoint.
    pub fn setpoint(&self) -> [f32; AXES] {
        self.limiter.position()
    }

    /// Runs the tick `now` (ticks must increase by one per call for the rate limits to hold in
    /// real time; the controller itself only compares them).
    pub fn tick<L: Link<'f>>(&mut self, now: u64, link: &mut L) -> Output {
        self.tick_until(now, link, || false)
    }

    /// [`Controller::tick`], its decode units also stopped once `out_of_time()` is true: it is
    /// asked before every unit but the first, so a pending frame still runs one unit a tick,
    /// and the pace hands the units left to the next ticks; from a [`Pace::Spread`]'s reserve
    /// tick on, a frame still pending runs at the cap unasked, so that the clock delays a frame
    /// but never loses it. A clock bounds a tick's cost where a unit's cost varies (a host's
    /// caches), which a count of units cannot.
    pub fn tick_until<L: Link<'f>>(
        &mut self,
        now: u64,
        link: &mut L,
        out_of_time: impl FnMut() -> bool,
    ) -> Output {
        let mut events = heapless::Vec::new();
        let mut accepted = None;
        self.stats.ticks += 1;
        self.receive(now, link, &mut events, &mut accepted);
        self.work_units(now, link, &mut events, &mut accepted, out_of_time);
        if self.mode == Mode::Tracking && self.watchdog.expired(now) {
            self.hold(HoldReason::Watchdog, &mut events);
        }
        self.follow_plan(now, &mut events);
        let target = match (self.mode, &self.plan) {
            (Mode::Tracking, Some(p)) => Some(p.reference()),
            _ => None,
        };
        let clip = self.limiter.step(target.as_ref());
        self.stats.velocity_clips += u64::from(clip.velocity);
        self.stats.acceleration_clips += u64::from(clip.acceleration);
        self.stats.bounds_clips += u64::from(clip.bounds);
        if let Some(axis) = clip.conflict {
            report(&mut events, &mut self.stats, Event::LimitConflict { axis });
        }
        let request = match (self.mode, &self.plan) {
            (Mode::Tracking, Some(p)) => p.current(now).and_then(|(_, s, _)| s.gripper),
            _ => None,
        };
        let before = self.gripper.state();
        let (closed, bounce) = self.gripper.update(request);
        if closed != before {
            self.stats.gripper_toggles += 1;
        }
        if let Some(ticks) = bounce {
            self.stats.gripper_bounces += 1;
            let e = Event::GripperBounce {
                requested_closed: !closed,
                ticks,
            };
            report(&mut events, &mut self.stats, e);
        }
        let map = self.spec.gripper;
        Output {
            tick: now,
            setpoint: self.limiter.position(),
            velocity: self.limiter.velocity(),
            reference: target,
            gripper_closed: closed,
            gripper: if closed { map.close } else { map.open },
            mode: self.mode,
            clip,
            accepted,
            events,
        }
    }

    /// Takes at most [`MAX_RECV`] messages: chunks are checked at once, frames start a job.
    fn receive<L: Link<'f>>(
        &mut self,
        now: u64,
        link: &mut L,
        events: &mut heapless::Vec<Event, MAX_EVENTS>,
        accepted: &mut Option<u32>,
    ) {
        for _ in 0..MAX_RECV {
            let Some(msg) = link.recv() else { break };
            match msg {
                Msg::Chunk(chunk) => {
                    if let Some(job) = self.job.take_if(|j| j.seq() <= chunk.seq) {
                        self.supersede(job, link, events);
                    }
                    self.offer(now, chunk, events, accepted);
                }
                Msg::Frame(frame) => {
                    if let Some(job) = self.job.take() {
                        self.supersede(job, link, events);
                    }
                    match Job::new(frame, &self.spec, self.head.is_some()) {
                        Ok(job) => {
                            self.job = Some(job);
                            (self.job_start, self.job_units) = (now, 0);
                        }
                        Err((reason, frame)) => {
                            self.stats.rejected += 1;
                            let e = Event::Rejected {
                                seq: frame.seq,
                                reason,
                            };
                            report(events, &mut self.stats, e);
                            link.release(frame.data);
                        }
                    }
                }
            }
        }
    }

    fn supersede<L: Link<'f>>(
        &mut self,
        job: Job<'f>,
        link: &mut L,
        events: &mut heapless::Vec<Event, MAX_EVENTS>,
    ) {
        self.stats.superseded += 1;
        report(
            events,
            &mut self.stats,
            Event::Superseded { seq: job.seq() },
        );
        link.release(job.into_buffer());
    }

    /// The decode units the pending job may run at `now` ([`Pace`]; with [`Pace::Spread`] in
    /// the units of [`unit_weight`]).
    fn tick_budget(&self, now: u64) -> u32 {
        let cap = u32::from(self.cfg.units_per_tick);
        let (
            Pace::Spread {
                ticks, min_units, ..
            },
            Some(job),
        ) = (self.cfg.pace, self.job.as_ref())
        else {
            return cap;
        };
        let expected = self.frame_units.get(payload_index(job.payload()));
        let expected = expected.copied().unwrap_or(0);
        // The ticks left in the budget, this one included, but the last: kept for the units
        // the count misses.
        let left = u64::from(ticks).saturating_sub(self.job_age(now));
        let remaining = u64::from(expected.saturating_sub(self.job_units));
        if left == 0 || remaining == 0 {
            return cap;
        }
        let share = remaining.div_ceil(left.saturating_sub(1).max(1));
        let share = u32::try_from(share).unwrap_or(cap);
        share.max(u32::from(min_units)).min(cap)
    }

    /// The pending job has reached its [`Pace::Spread`]'s reserve tick: it runs at the cap,
    /// whatever the clock says, so that the clock never costs a frame.
    fn in_reserve(&self, now: u64) -> bool {
        let elapsed = self.job_age(now).saturating_add(1);
        matches!(self.cfg.pace, Pace::Spread { ticks, .. } if elapsed >= u64::from(ticks))
    }

    /// Ticks since the pending job arrived (0 in its first tick).
    fn job_age(&self, now: u64) -> u64 {
        now.saturating_sub(self.job_start)
    }

    /// Spends the tick's decode budget on the pending job.
    fn work_units<L: Link<'f>>(
        &mut self,
        now: u64,
        link: &mut L,
        events: &mut heapless::Vec<Event, MAX_EVENTS>,
        accepted: &mut Option<u32>,
        mut out_of_time: impl FnMut() -> bool,
    ) {
        let budget = self.tick_budget(now);
        let timed = !self.in_reserve(now);
        let mut spent = 0u32;
        while spent < budget {
            let Some(job) = self.job.as_mut() else { break };
            if spent > 0 && timed && out_of_time() {
                self.stats.time_cuts += 1;
                break;
            }
            let kind = job.next_kind();
            let weight = unit_weight(self.cfg.pace, kind);
            let carries = matches!(self.decoder, Decoder::Chain(c) if c.carry != Carry::Off);
            let anchor = if carries && job.chooses_next() {
                self.plan
                    .as_ref()
                    .and_then(|p| anchor_at(&self.spec, p, job.obs_tick()))
            } else {
                None
            };
            let mut ctx = Ctx {
                spec: &self.spec,
                head: self.head.as_ref(),
                decoder: &self.decoder,
                confidence: &self.confidence,
                topk: &mut self.topk,
                unit: self.cfg.unit,
                work: self.work,
                modes: &mut self.modes,
                anchor,
                kernels: &self.kernels,
            };
            self.stats.decode_units += 1;
            if kind == UnitKind::Decode {
                self.stats.topk_units += 1;
            }
            spent = spent.saturating_add(weight);
            self.job_units = self.job_units.saturating_add(weight);
            let progress = job.unit(&mut ctx);
            let (seq, payload) = (job.seq(), job.payload());
            if progress == Progress::Pending {
                continue;
            }
            if let Some(job) = self.job.take() {
                link.release(job.into_buffer());
            }
            match progress {
                Progress::Done(chunk) => {
                    if let Some(n) = self.frame_units.get_mut(payload_index(payload)) {
                        *n = self.job_units;
                    }
                    if let Pace::Spread { ticks, .. } = self.cfg.pace {
                        if self.job_age(now) >= u64::from(ticks) {
                            self.stats.late_decodes += 1;
                        }
                    }
                    self.offer(now, chunk, events, accepted);
                }
                Progress::Failed(reason) => {
                    self.stats.rejected += 1;
                    report(events, &mut self.stats, Event::Rejected { seq, reason });
                }
                Progress::Pending => {}
            }
            break;
        }
    }

    /// Checks a decoded chunk and makes it the plan.
    fn offer(
        &mut self,
        now: u64,
        chunk: Chunk,
        events: &mut heapless::Vec<Event, MAX_EVENTS>,
        accepted: &mut Option<u32>,
    ) {
        if let Err(reason) = self.admissible(now, &chunk) {
            self.stats.rejected += 1;
            let e = Event::Rejected {
                seq: chunk.seq,
                reason,
            };
            report(events, &mut self.stats, e);
            return;
        }
        let anchor = match (self.mode, &self.plan) {
            (Mode::Tracking, Some(p)) => p.reference(),
            _ => self.limiter.position(),
        };
        *accepted = Some(chunk.seq);
        self.last_seq = Some(chunk.seq);
        self.plan = Some(Plan::new(chunk, anchor, self.cfg.step_ticks));
        self.watchdog.feed(now);
        self.mode = Mode::Tracking;
        self.scale = 1.0;
        self.slowed = false;
        self.clamp_reported = false;
        self.stats.accepted += 1;
    }

    fn admissible(&self, now: u64, chunk: &Chunk) -> Result<(), Reject> {
        if let Some(last) = self.last_seq {
            if chunk.seq <= last {
                return Err(Reject::OutOfOrder {
                    seq: chunk.seq,
                    last,
                });
            }
        }
        let Some(age) = now.checked_sub(chunk.obs_tick) else {
            return Err(Reject::FromFuture {
                obs_tick: chunk.obs_tick,
                now,
            });
        };
        let horizon = chunk.steps.len() as u64 * u64::from(self.cfg.step_ticks);
        if age >= horizon && !chunk.steps.is_empty() {
            return Err(Reject::Stale { age, horizon });
        }
        chunk.check(&self.cfg.max_step)
    }

    fn hold(&mut self, reason: HoldReason, events: &mut heapless::Vec<Event, MAX_EVENTS>) {
        let seq = self.plan.as_ref().map_or(0, |p| p.chunk().seq);
        self.mode = Mode::Holding(reason);
        self.plan = None;
        self.stats.holds += 1;
        if reason != HoldReason::LowConfidence {
            report(events, &mut self.stats, Event::Hold { reason, seq });
        }
    }

    /// Gates the running step, advances the reference and keeps it in the box.
    fn follow_plan(&mut self, now: u64, events: &mut heapless::Vec<Event, MAX_EVENTS>) {
        if self.mode != Mode::Tracking {
            return;
        }
        let Some(plan) = self.plan.as_ref() else {
            return;
        };
        let seq = plan.chunk().seq;
        let Some((k, step, started)) = plan.current(now) else {
            self.hold(HoldReason::Exhausted, events);
            return;
        };
        if started {
            let gate = self.cfg.gate;
            match gate.assess(step.confidence) {
                Verdict::Go => {
                    self.scale = 1.0;
                    self.slowed = false;
                }
                Verdict::Slow(scale) => {
                    self.scale = scale;
                    self.stats.slowed_steps += 1;
                    if !self.slowed {
                        let e = Event::SlowDown {
                            seq,
                            step: k,
                            peak_mass: step.confidence,
                            threshold: gate.slow_below,
                        };
                        report(events, &mut self.stats, e);
                    }
                    self.slowed = true;
                }
                Verdict::Hold => {
                    let e = Event::LowConfidence {
                        seq,
                        step: k,
                        peak_mass: step.confidence,
                        threshold: gate.hold_below,
                    };
                    report(events, &mut self.stats, e);
                    self.hold(HoldReason::LowConfidence, events);
                    return;
                }
            }
        }
        let scale = self.scale;
        let Some(plan) = self.plan.as_mut() else {
            return;
        };
        plan.advance(now, scale);
        let (r, clamped) = self.limiter.clamp(&plan.reference());
        plan.set_reference(r);
        if let Some(axis) = clamped {
            if !self.clamp_reported {
                self.clamp_reported = true;
                report(events, &mut self.stats, Event::WorkspaceClamp { seq, axis });
            }
        }
    }
}
