//! The iceoryx2 side: configuration, node, services and the ports of each daemon.
//!
//! Services (P = `--service-prefix`, default `reach`):
//!
//! | service            | pattern        | payload        | writer     | reader     |
//! |--------------------|----------------|----------------|------------|------------|
//! | `P/state`          | publish-subscribe | [`StateSample`]  | plant (max 1) | controller |
//! | `P/torque`         | publish-subscribe | [`TorqueSample`] | controller (max 1) | plant |
//! | `P/status`         | publish-subscribe | [`Status`]       | both (heartbeat) | tools |
//! | `P/state/event`    | event          | —              | plant      | controller |
//! | `P/torque/event`   | event          | —              | controller | plant      |
//!
//! `max_publishers = 1` on `P/torque` is the controller lock: a second controller cannot create
//! its publisher and is refused with [`SetupError::Busy`]; the same holds for a second plant on
//! `P/state`. The iceoryx2 file prefix is derived from P too (`iox2_P_`), so that the shared-memory
//! and lock files of one instance (in /dev/shm and under the iceoryx2 root, /tmp/iceoryx2 by
//! default) carry its name and parallel instances never meet.

use core::fmt;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use reach_shared::msg::{StateSample, Status, TorqueSample};

/// The iceoryx2 service flavour: inter-process, shared memory, allocation-free loans
/// ([`crate::service::RtService`]).
pub type Svc = crate::service::RtService;

pub type StatePub = Publisher<Svc, StateSample, ()>;
pub type StateSub = Subscriber<Svc, StateSample, ()>;
pub type TorquePub = Publisher<Svc, TorqueSample, ()>;
pub type TorqueSub = Subscriber<Svc, TorqueSample, ()>;
pub type StatusPub = Publisher<Svc, Status, ()>;

/// Subscriber queue depth on the state and torque services. With safe overflow the oldest sample
/// is dropped when full; the readers always act on the newest one.
pub const QUEUE_DEPTH: usize = 4;

/// A set-up failure (never on the per-sample path).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SetupError {
    /// The prefix is not `[A-Za-z0-9_-]{1,32}`.
    Prefix(String),
    /// The iceoryx2 configuration could not be read or adjusted.
    Config(String),
    /// Node, service or port creation failed.
    Iceoryx(String),
    /// The single-writer port is taken: another process of this role is running.
    Busy(String),
}

impl fmt::Display for SetupError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SetupError::Prefix(m) | SetupError::Config(m) | SetupError::Iceoryx(m) => {
                f.write_str(m)
            }
            SetupError::Busy(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for SetupError {}

fn iox<E: fmt::Debug>(what: &str) -> impl FnOnce(E) -> SetupError + '_ {
    move |e| SetupError::Iceoryx(format!("{what}: {e:?}"))
}

/// Checks a service prefix.
pub fn check_prefix(prefix: &str) -> Result<(), SetupError> {
    let ok = !prefix.is_empty()
        && prefix.len() <= 32
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(SetupError::Prefix(format!(
            "--service-prefix {prefix:?} must be 1 to 32 characters of [A-Za-z0-9_-]"
        )))
    }
}

/// The iceoryx2 file prefix of an instance: `iox2_<prefix>_`.
pub fn file_prefix(prefix: &str) -> String {
    format!("iox2_{prefix}_")
}

/// The iceoryx2 configuration of an instance: `config_file` if given (else iceoryx2's own lookup:
/// `config/iceoryx2.toml`, the user's, `/etc/iceoryx2/iceoryx2.toml`, built-in defaults), with the
/// file prefix set from the service prefix.
pub fn config(prefix: &str, config_file: Option<&std::path::Path>) -> Result<Config, SetupError> {
    check_prefix(prefix)?;
    let mut cfg = match config_file {
        Some(p) => {
            let s = p.to_str().ok_or_else(|| {
                SetupError::Config(format!("iceoryx2 config path {} is not UTF-8", p.display()))
            })?;
            let fp = FilePath::new(s.as_bytes())
                .map_err(|e| SetupError::Config(format!("iceoryx2 config path {s:?}: {e:?}")))?;
            Config::from_file(&fp).map_err(|e| {
                SetupError::Config(format!("cannot read iceoryx2 config {s:?}: {e:?}"))
            })?
        }
        None => Config::global_config().clone(),
    };
    let fp = file_prefix(prefix);
    cfg.global.prefix = FileName::new(fp.as_bytes())
        .map_err(|e| SetupError::Config(format!("iceoryx2 prefix {fp:?}: {e:?}")))?;
    // Dead nodes are cleaned explicitly (and reported) by `open_node`.
    Ok(cfg)
}

/// Service names of an instance.
#[derive(Debug, Clone)]
pub struct Names {
    pub state: ServiceName,
    pub torque: ServiceName,
    pub status: ServiceName,
    pub state_event: ServiceName,
    pub torque_event: ServiceName,
}

impl Names {
    pub fn new(prefix: &str) -> Result<Self, SetupError> {
        check_prefix(prefix)?;
        let n = |s: &str| {
            let full = format!("{prefix}/{s}");
            ServiceName::new(&full).map_err(|e| SetupError::Iceoryx(format!("{full}: {e:?}")))
        };
        Ok(Names {
            state: n("state")?,
            torque: n("torque")?,
            status: n("status")?,
            state_event: n("state/event")?,
            torque_event: n("torque/event")?,
        })
    }
}

/// What the start-up cleanup found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Cleanup {
    pub alive: u64,
    pub dead_removed: u64,
    pub dead_failed: u64,
    pub inaccessible: u64,
}

/// Creates the node `name` (iceoryx2 signal handling off: the daemons install their own) and
/// removes what dead nodes of this instance left behind (a crashed plant or controller), logging
/// what it found.
pub fn open_node(name: &str, cfg: &Config) -> Result<(Node<Svc>, Cleanup), SetupError> {
    let node_name = NodeName::new(name).map_err(iox("node name"))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(iox("cannot create the iceoryx2 node"))?;
    let mut c = Cleanup::default();
    let _ = Node::<Svc>::list(cfg, |s| {
        match s {
            NodeState::Alive(_) => c.alive += 1,
            NodeState::Dead(_) => {}
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => c.inaccessible += 1,
        }
        CallbackProgression::Continue
    });
    let st = node.try_cleanup_dead_nodes();
    c.dead_removed = st.cleanups;
    c.dead_failed = st.failed_cleanups;
    if c.dead_removed > 0 || c.dead_failed > 0 {
        tracing::warn!(
            "iceoryx2 start-up cleanup: removed {} dead node(s), {} could not be removed",
            c.dead_removed,
            c.dead_failed
        );
    } else {
        tracing::info!(
            "iceoryx2 start-up cleanup: no dead nodes ({} alive node(s) with prefix {})",
            c.alive,
            cfg.global.prefix
        );
    }
    Ok((node, c))
}

pub type StateService = publish_subscribe::PortFactory<Svc, StateSample, ()>;
pub type TorqueService = publish_subscribe::PortFactory<Svc, TorqueSample, ()>;
pub type StatusService = publish_subscribe::PortFactory<Svc, Status, ()>;
pub type EventService = event::PortFactory<Svc>;

/// All services of an instance, opened or created with the same QoS by either side (iceoryx2
/// treats an opener's QoS as minimum requirements, so both must ask for the same).
pub struct Services {
    pub names: Names,
    pub state: StateService,
    pub torque: TorqueService,
    pub status: StatusService,
    pub state_event: EventService,
    pub torque_event: EventService,
}

impl Services {
    pub fn open(node: &Node<Svc>, names: Names) -> Result<Self, SetupError> {
        let state = node
            .service_builder(&names.state)
            .publish_subscribe::<StateSample>()
            .max_publishers(1)
            .max_subscribers(4)
            .max_nodes(8)
            .subscriber_max_buffer_size(QUEUE_DEPTH)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(iox("state service"))?;
        let torque = node
            .service_builder(&names.torque)
            .publish_subscribe::<TorqueSample>()
            .max_publishers(1)
            .max_subscribers(4)
            .max_nodes(8)
            .subscriber_max_buffer_size(QUEUE_DEPTH)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(iox("torque service"))?;
        let status = node
            .service_builder(&names.status)
            .publish_subscribe::<Status>()
            .max_publishers(4)
            .max_subscribers(4)
            .max_nodes(8)
            .subscriber_max_buffer_size(8)
            .subscriber_max_borrowed_samples(2)
            .history_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(iox("status service"))?;
        let ev = |name: &ServiceName, what: &'static str| {
            node.service_builder(name)
                .event()
                .max_notifiers(2)
                .max_listeners(4)
                .max_nodes(8)
                .event_id_max_value(4)
                .open_or_create()
                .map_err(iox(what))
        };
        let state_event = ev(&names.state_event, "state event service")?;
        let torque_event = ev(&names.torque_event, "torque event service")?;
        Ok(Services {
            names,
            state,
            torque,
            status,
            state_event,
            torque_event,
        })
    }

    /// Publishers of state (a plant is attached).
    pub fn plant_attached(&self) -> bool {
        self.state.dynamic_config().number_of_publishers() > 0
    }

    /// A controller is attached: it holds the torque publisher and subscribes to state.
    pub fn controller_attached(&self) -> bool {
        self.torque.dynamic_config().number_of_publishers() > 0
            && self.state.dynamic_config().number_of_subscribers() > 0
    }
}

fn busy_or(
    what: &str,
    role: &str,
    name: &ServiceName,
) -> impl FnOnce(PublisherCreateError) -> SetupError {
    let (what, role, name) = (what.to_string(), role.to_string(), name.to_string());
    move |e| match e {
        PublisherCreateError::ExceedsMaxSupportedPublishers => SetupError::Busy(format!(
            "another {role} is already running on service {name} (its single publisher is taken); \
             stop it first or use another --service-prefix"
        )),
        e => SetupError::Iceoryx(format!("{what}: {e:?}")),
    }
}

/// The plant's ports.
pub struct PlantPorts {
    pub state: StatePub,
    pub torque: TorqueSub,
    pub state_notifier: Notifier<Svc>,
    pub torque_listener: Listener<Svc>,
    pub status: StatusPub,
}

impl PlantPorts {
    /// The state publisher is created first: a second plant is refused before it touches anything.
    pub fn open(s: &Services) -> Result<Self, SetupError> {
        let state = s
            .state
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(busy_or("state publisher", "plant", &s.names.state))?;
        let torque = s
            .torque
            .subscriber_builder()
            .buffer_size(QUEUE_DEPTH)
            .create()
            .map_err(iox("torque subscriber"))?;
        let state_notifier = s
            .state_event
            .notifier_builder()
            .create()
            .map_err(iox("state notifier"))?;
        let torque_listener = s
            .torque_event
            .listener_builder()
            .create()
            .map_err(iox("torque listener"))?;
        let status = s
            .status
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(iox("status publisher"))?;
        Ok(PlantPorts {
            state,
            torque,
            state_notifier,
            torque_listener,
            status,
        })
    }
}

/// The controller's ports.
pub struct ControllerPorts {
    pub state: StateSub,
    pub torque: TorquePub,
    pub state_listener: Listener<Svc>,
    pub torque_notifier: Notifier<Svc>,
    pub status: StatusPub,
}

impl ControllerPorts {
    /// The torque publisher is created first: it is the controller lock (max 1 publisher), so a
    /// second controller is refused with [`SetupError::Busy`] before it subscribes to anything.
    pub fn open(s: &Services) -> Result<Self, SetupError> {
        let torque = s
            .torque
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(busy_or("torque publisher", "controller", &s.names.torque))?;
        let state = s
            .state
            .subscriber_builder()
            .buffer_size(QUEUE_DEPTH)
            .create()
            .map_err(iox("state subscriber"))?;
        let state_listener = s
            .state_event
            .listener_builder()
            .create()
            .map_err(iox("state listener"))?;
        let torque_notifier = s
            .torque_event
            .notifier_builder()
            .create()
            .map_err(iox("torque notifier"))?;
        let status = s
            .status
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(iox("status publisher"))?;
        Ok(ControllerPorts {
            state,
            torque,
            state_listener,
            torque_notifier,
            status,
        })
    }
}

/// A failure on the per-sample path: small and `Copy`, counted and reported at the end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HotError {
    Loan,
    Send,
    Receive,
    Notify,
    Wait,
}

impl fmt::Display for HotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            HotError::Loan => "loan",
            HotError::Send => "send",
            HotError::Receive => "receive",
            HotError::Notify => "notify",
            HotError::Wait => "wait",
        })
    }
}

/// Counts of [`HotError`]s.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HotErrors {
    pub loan: u64,
    pub send: u64,
    pub receive: u64,
    pub notify: u64,
    pub wait: u64,
}

impl HotErrors {
    #[inline]
    pub fn count(&mut self, e: HotError) {
        match e {
            HotError::Loan => self.loan += 1,
            HotError::Send => self.send += 1,
            HotError::Receive => self.receive += 1,
            HotError::Notify => self.notify += 1,
            HotError::Wait => self.wait += 1,
        }
    }

    pub fn total(&self) -> u64 {
        self.loan + self.send + self.receive + self.notify + self.wait
    }
}

/// Publishes `value` by loaning a shared-memory slot and writing it in place.
#[inline]
pub fn publish<T: fmt::Debug + ZeroCopySend + Copy>(
    p: &Publisher<Svc, T, ()>,
    value: T,
) -> Result<(), HotError> {
    let s = p.loan_uninit().map_err(|_| HotError::Loan)?;
    let s = s.write_payload(value);
    s.send().map_err(|_| HotError::Send)?;
    Ok(())
}

/// Drains `sub` and returns the newest sample (copied out) and how many older ones were skipped.
#[inline]
pub fn receive_newest<T: fmt::Debug + ZeroCopySend + Copy>(
    sub: &Subscriber<Svc, T, ()>,
) -> Result<(Option<T>, u64), HotError> {
    let mut newest = None;
    let mut skipped = 0u64;
    loop {
        match sub.receive() {
            Ok(Some(s)) => {
                if newest.is_some() {
                    skipped += 1;
                }
                newest = Some(*s.payload());
            }
            Ok(None) => return Ok((newest, skipped)),
            Err(_) => return Err(HotError::Receive),
        }
    }
}

/// Below this a timed wait only polls: iceoryx2 0.10's socket-based event truncates the timeout
/// to whole microseconds for `SO_RCVTIMEO` (`Duration::as_timeval`), and a zero `SO_RCVTIMEO`
/// means *no* timeout, so a wait of 1–999 ns blocked until the next notification — forever when
/// the peer had died (seen: the plant hung in `recvfrom` after its controller was killed).
pub const MIN_TIMED_WAIT_NS: u64 = 1_000;

/// Waits on `l` for at most `timeout_ns` (below [`MIN_TIMED_WAIT_NS`]: poll once). Returns true
/// if at least one event came.
#[inline]
pub fn wait_event(l: &Listener<Svc>, timeout_ns: u64) -> Result<bool, HotError> {
    let n = if timeout_ns < MIN_TIMED_WAIT_NS {
        l.try_wait(|_| {})
    } else {
        l.timed_wait(|_| {}, core::time::Duration::from_nanos(timeout_ns))
    };
    match n {
        Ok(n) => Ok(n > 0),
        // A signal (SIGINT/SIGTERM) interrupted the wait: not an error, the caller checks its
        // stop flag.
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
        Err(_) => Err(HotError::Wait),
    }
}

/// Removes the domain's persistent management segment (`iox2_P_*_node.*.global_mgmt` in
/// /dev/shm: iceoryx2 keeps a node counter there and never deletes it) once no node of this
/// instance exists any more. Call after every port, service and node was dropped; it is what
/// leaves /dev/shm clean after a clean stop. Returns true if the segment was removed.
///
/// If another process of the same instance starts in the instant between the check and the
/// removal, it keeps its mapping and a later node recreates the segment; node ids stay unique
/// (they combine pid, creation time and that counter).
pub fn release_domain(cfg: &Config) -> bool {
    let mut nodes = 0u64;
    if Node::<Svc>::list(cfg, |_| {
        nodes += 1;
        CallbackProgression::Continue
    })
    .is_err()
    {
        return false;
    }
    if nodes > 0 {
        tracing::info!(
            "iceoryx2 instance {} still has {nodes} node(s): its management segment stays",
            cfg.global.prefix
        );
        return false;
    }
    // SAFETY: no node of this iceoryx2 domain (prefix) exists any more (just listed), which is
    // the precondition of removing its global management segment; see the race note above.
    match unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(cfg) } {
        Ok(removed) => removed,
        Err(e) => {
            tracing::warn!("cannot remove the iceoryx2 management segment: {e:?}");
            false
        }
    }
}
