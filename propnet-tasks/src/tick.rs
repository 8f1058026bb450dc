//! The tick every task's controller runs in: firmware calls [`Controller::tick`] once per
//! control period with the latest sensor reading and sends the returned command to the
//! actuator. The tick logic is the same for every task; a task is a [`Policy`].
//!
//! Every fault has a defined outcome, and the command is never non-finite:
//!
//! | fault | outcome |
//! |---|---|
//! | dropped reading | safe action, [`Flags::DROPPED`] |
//! | stale reading (sequence number not advanced) | safe action, [`Flags::STALE`] |
//! | NaN/Inf in a reading | safe action, [`Flags::NON_FINITE`] |
//! | planning error | safe action, [`Flags::PLAN_FAILED`] |
//! | tick over its budget | safe action, [`Flags::OVERRUN`] (the plan is kept as the next warm start) |
//! | non-finite command | safe action, [`Flags::NON_FINITE_OUTPUT`] |
//!
//! The safe actions: the rope, zero impulses; the cradle, keep holding; the box, the pusher
//! stopped. A corrupted blob is refused at [`boot`] with the core's error, and nothing runs.

use propnet_core::graph::MAX_STATE;
use propnet_core::{Error, Model, Work};

/// Rows a reading holds: the most objects of any task (the rope's 20 masses and 2
/// cylinders).
pub const ROWS: usize = crate::rope::N;

/// What happened at a tick, as bits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Flags(pub u8);

impl Flags {
    /// No reading arrived.
    pub const DROPPED: Flags = Flags(1);
    /// The reading's sequence number did not advance.
    pub const STALE: Flags = Flags(2);
    /// The reading held NaN or infinity.
    pub const NON_FINITE: Flags = Flags(4);
    /// The planner returned an error.
    pub const PLAN_FAILED: Flags = Flags(8);
    /// The tick exceeded its compute budget.
    pub const OVERRUN: Flags = Flags(16);
    /// The computed command was not finite.
    pub const NON_FINITE_OUTPUT: Flags = Flags(32);

    /// Whether every bit of `f` is set.
    pub fn has(self, f: Flags) -> bool {
        self.0 & f.0 == f.0
    }

    /// Whether the tick held the safe action.
    pub fn safe(self) -> bool {
        self.0 != 0
    }
}

/// A sensor reading: a sequence number and one state row per object (rope: masses, then
/// cylinders; box: the boxes the camera sees).
#[derive(Clone, Debug)]
pub struct Reading {
    /// Increments with every new measurement.
    pub seq: u32,
    /// State rows.
    pub rows: [[f32; MAX_STATE]; ROWS],
    /// Rows in use.
    pub n: usize,
}

impl Reading {
    /// A reading of `rows` (at most [`ROWS`]; more are dropped) with sequence number `seq`.
    pub fn new(seq: u32, rows: &[[f32; MAX_STATE]]) -> Self {
        let n = rows.len().min(ROWS);
        let mut r = Self {
            seq,
            rows: [[0.0; MAX_STATE]; ROWS],
            n,
        };
        r.rows[..n].copy_from_slice(&rows[..n]);
        r
    }

    /// The rows in use.
    pub fn rows(&self) -> &[[f32; MAX_STATE]] {
        &self.rows[..self.n.min(ROWS)]
    }
}

/// The command of one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command<A> {
    /// The actuator command.
    pub action: A,
    /// What happened.
    pub flags: Flags,
}

/// Boots the controller: validates `blob` and binds it to the static memory. A corrupted
/// blob is refused with the core's error and nothing runs.
pub fn boot(blob: &'static [u8]) -> Result<Model<'static>, Error> {
    Model::from_blob(blob)
}

/// A task's control law inside the firmware tick.
pub trait Policy {
    /// The actuator command.
    type Action: Copy;
    /// The action held when a tick cannot compute one.
    fn safe(&self) -> Self::Action;
    /// Computes the command of tick `t` from a usable reading.
    fn act(&mut self, t: usize, reading: &Reading) -> Result<Self::Action, Error>;
    /// Tick `t` had no usable reading (dropped, stale or non-finite).
    fn missed(&mut self, _t: usize) {}
    /// The command emitted at the end of every tick (safe or not).
    fn emitted(&mut self, _a: &Self::Action) {}
    /// Whether every component of `a` is finite.
    fn finite(a: &Self::Action) -> bool;
    /// The arithmetic the policy's model passes have done so far (its engine's
    /// [`Work`]): [`Controller::tick`] gives a tick's share to the clock, which may charge
    /// the tick by it ([`crate::clock`]). A policy without a model does none.
    fn work(&self) -> Work {
        Work::default()
    }
}

/// The firmware's tick logic around a [`Policy`].
pub struct Controller<P> {
    policy: P,
    last_seq: Option<u32>,
    tick: usize,
    budget: u64,
}

impl<P: Policy> Controller<P> {
    /// A controller over `policy` with a compute budget per tick, in the unit of the clock
    /// given to [`Controller::tick`] (the MCU's instructions or estimated cycles, or µs of
    /// host time).
    pub fn new(policy: P, budget: u64) -> Self {
        Self {
            policy,
            last_seq: None,
            tick: 0,
            budget,
        }
    }

    /// One tick: `reading` is the latest measurement (None if none arrived); `elapsed`
    /// reports the tick's compute time once planning is done, given the work the planning
    /// did (the MCU's own clock, which can ignore it; the simulator's host time; or a cost
    /// model of the MCU that charges the work, [`crate::clock::m4_cycles`]), judged against
    /// the budget given to [`Controller::new`].
    pub fn tick(
        &mut self,
        reading: Option<&Reading>,
        elapsed: &mut dyn FnMut(Work) -> u64,
    ) -> Command<P::Action> {
        let cmd = self.decide(reading, elapsed);
        self.policy.emitted(&cmd.action);
        cmd
    }

    fn decide(
        &mut self,
        reading: Option<&Reading>,
        elapsed: &mut dyn FnMut(Work) -> u64,
    ) -> Command<P::Action> {
        let t = self.tick;
        self.tick += 1;
        let safe_action = self.policy.safe();
        let safe = |flags| Command {
            action: safe_action,
            flags,
        };
        let r = match reading {
            None => None,
            Some(r) if Some(r.seq) == self.last_seq => {
                self.policy.missed(t);
                return safe(Flags::STALE);
            }
            Some(r)
                if r.rows()
                    .iter()
                    .any(|row| row.iter().any(|v| !v.is_finite())) =>
            {
                self.policy.missed(t);
                return safe(Flags::NON_FINITE);
            }
            Some(r) => Some(r),
        };
        let Some(r) = r else {
            self.policy.missed(t);
            return safe(Flags::DROPPED);
        };
        self.last_seq = Some(r.seq);
        let before = self.policy.work();
        let cmd = match self.policy.act(t, r) {
            Err(_) => safe(Flags::PLAN_FAILED),
            // Late: the command would miss its slot; the plan stays as the next warm start.
            Ok(_) if elapsed(self.policy.work().since(before)) > self.budget => {
                safe(Flags::OVERRUN)
            }
            Ok(a) => Command {
                action: a,
                flags: Flags::default(),
            },
        };
        if P::finite(&cmd.action) {
            cmd
        } else {
            safe(Flags::NON_FINITE_OUTPUT)
        }
    }

    /// The policy (the task's planner state).
    pub fn policy(&self) -> &P {
        &self.policy
    }
}
