//! Fuzzing, as property tests with 10 000 cases each, in release
//! (`tools/test` runs this target with `--release`; in a debug build each property runs a
//! tenth of the cases):
//! - the CAN decoders over random identifiers, lengths and payloads: never panic; whatever
//!   decodes is within the DBC's ranges (it encodes again to the same message); a frame with a
//!   valid CRC but an out-of-range or inconsistent field is refused with its reason;
//! - the input collector over random interleavings of frames of this, earlier and later
//!   cycles, duplicates and garbage: never panics, never takes a frame of another cycle;
//! - the configuration parser over random mutations of `systemd/finforced.toml`: never
//!   panics, every error names a field or a line;
//! - operator commands with random fields, on the wire and decided: applied whole (every named
//!   value in force, nothing else changed) or refused whole.

use std::collections::{BTreeSet, VecDeque};
use std::time::{Instant, SystemTime};

use finforce::can::bus::{BusError, CanBus, RxEvent};
use finforce::can::codec::{
    self, alive_of, encode, id, Hpu, Msg, Sensor, SensorStatus, ValveStatus,
};
use finforce::can::crc::frame_crc;
use finforce::can::{decode, Frame, RxError};
use finforce::daemon::command::{Command, LinkChange, SwimChange};
use finforce::daemon::config::{Config, ConfigError};
use finforce::daemon::cycle::Params;
use finforce::daemon::inputs::Receiver;
use finforce::ipc::command_service::CommandRequest;
use proptest::prelude::*;
use proptest::test_runner::Config as PtConfig;

const EXAMPLE: &str = include_str!("../systemd/finforced.toml");

/// 10 000 cases per property in release (a tenth in debug), unless `PROPTEST_CASES` says
/// otherwise (a long exploration: `PROPTEST_CASES=1000000 PROPTEST_RNG_SEED=random`).
/// `tools/test` fixes `PROPTEST_RNG_SEED` so that CI runs the same cases every time.
fn cases() -> PtConfig {
    let default = PtConfig::default();
    let cases = if std::env::var_os("PROPTEST_CASES").is_some() {
        default.cases
    } else if cfg!(debug_assertions) {
        1_000
    } else {
        10_000
    };
    PtConfig { cases, ..default }
}

/// Our identifiers, to aim half the random frames at.
const OURS: [u16; 10] = [
    id::SYNC,
    0x0A0,
    0x0A1,
    id::VALVE_STATUS,
    0x101,
    0x102,
    0x103,
    0x104,
    id::HPU_STATUS,
    id::FINFORCED_STATUS,
];

fn any_id() -> impl Strategy<Value = u16> {
    prop_oneof![prop::sample::select(OURS.to_vec()), 0u16..=0x7FF]
}

/// A frame with its CRC byte made right for its identifier and length.
fn with_crc(id: u16, mut data: Vec<u8>) -> Frame {
    if let Some(last) = data.len().checked_sub(1) {
        data[last] = frame_crc(id, &data[..last]);
    }
    Frame::new(id, &data).unwrap()
}

/// Decoded values stay within the DBC: encoding them again gives the same message.
fn reencodes(rx: &finforce::can::Rx) -> Result<(), TestCaseError> {
    let f = encode(&rx.msg, rx.alive).map_err(|e| {
        TestCaseError::fail(format!("{:?} decoded but does not encode: {e}", rx.msg))
    })?;
    let again = decode(&f).map_err(|e| TestCaseError::fail(format!("{e}")))?;
    prop_assert_eq!(again.msg, rx.msg);
    Ok(())
}

proptest! {
    #![proptest_config(cases())]

    #[test]
    fn any_frame_decodes_or_is_refused_without_panic(
        id in any_id(),
        data in prop::collection::vec(any::<u8>(), 0..=8),
    ) {
        let f = Frame::new(id, &data).unwrap();
        match decode(&f) {
            Ok(rx) => {
                prop_assert_eq!(Some(data.len()), codec::dlc_of(id));
                reencodes(&rx)?;
            }
            Err(RxError::UnknownId { .. }) => prop_assert!(codec::dlc_of(id).is_none()),
            Err(RxError::Length { expected, .. }) => prop_assert_ne!(expected, data.len()),
            Err(e) => prop_assert!(
                matches!(e, RxError::Crc { .. } | RxError::OutOfRange { .. }),
                "{e}"
            ),
        }
    }

    #[test]
    fn a_frame_with_a_valid_crc_is_taken_only_within_the_dbc(
        id in prop::sample::select(OURS.to_vec()),
        body in prop::collection::vec(any::<u8>(), 8),
    ) {
        let len = codec::dlc_of(id).unwrap();
        let f = with_crc(id, body[..len].to_vec());
        match decode(&f) {
            Ok(rx) => reencodes(&rx)?,
            // the only reason left is a field's: named, with its range
            Err(RxError::OutOfRange { signal, value, min, max, .. }) => {
                prop_assert!(!signal.is_empty());
                prop_assert!(value < min || value > max || !value.is_finite(), "{signal} {value}");
            }
            Err(e) => prop_assert!(false, "a valid CRC refused for {e}"),
        }
    }
}

/// A queue of frames as a bus: the collector takes them in order, then finds it empty.
struct Queue(VecDeque<Frame>);

impl CanBus for Queue {
    fn send(&mut self, _frame: &Frame) -> Result<(), BusError> {
        Ok(())
    }
    fn recv(&mut self, _deadline: Instant) -> Result<Option<RxEvent>, BusError> {
        Ok(self.0.pop_front().map(RxEvent::untimed))
    }
    fn drain(&mut self) -> Result<usize, BusError> {
        let n = self.0.len();
        self.0.clear();
        Ok(n)
    }
}

/// One frame the collector may meet: a node's frame of the cycle `offset` away from the
/// running one (0: this cycle's), or garbage on a node identifier.
#[derive(Debug, Clone)]
enum Item {
    Node { src: usize, offset: i8 },
    Garbage { src: usize, data: Vec<u8> },
}

fn item() -> impl Strategy<Value = Item> {
    prop_oneof![
        4 => (0usize..6, -7i8..=7).prop_map(|(src, offset)| Item::Node { src, offset }),
        // random bytes that happen to make a valid frame (length, CRC and counter right,
        // about 1 in 37 000) are a frame, not garbage: the collector rightly takes them
        1 => (0usize..6, prop::collection::vec(any::<u8>(), 0..=8))
            .prop_filter("garbage, not a valid frame", |(src, data)| {
                Frame::new(SRC_IDS[*src], data).is_some_and(|f| decode(&f).is_err())
            })
            .prop_map(|(src, data)| Item::Garbage { src, data }),
    ]
}

const SRC_IDS: [u16; 6] = [0x101, 0x102, 0x103, 0x104, id::HPU_STATUS, id::VALVE_STATUS];

/// A frame carrying its cycle in its values: force `100 offset + 10 link` N, position
/// `0.1 offset` mm, supply `5 + 0.1 offset` MPa.
fn node_frame(src: usize, offset: i8, cycle: u16) -> Frame {
    let o = f64::from(offset);
    let msg = match src {
        0..=3 => Msg::Sensor(Sensor {
            link: src,
            force_n: 100.0 * o + 10.0 * src as f64,
            position_m: 1e-4 * o,
            status: SensorStatus::OK,
        }),
        4 => Msg::Hpu(Hpu {
            supply_pa: 5.0e6 + 1.0e5 * o,
            pump_on: true,
            pressure_valid: true,
        }),
        _ => Msg::ValveStatus(ValveStatus {
            wd_tripped: [offset != 0; 4],
            active: [offset == 0; 4],
        }),
    };
    let c = cycle.wrapping_add_signed(i16::from(offset));
    encode(&msg, alive_of(c)).unwrap()
}

proptest! {
    #![proptest_config(cases())]

    #[test]
    fn the_collector_takes_only_this_cycles_frames(
        cycles in prop::collection::vec(prop::collection::vec(item(), 0..16), 1..6),
        start in any::<u16>(),
    ) {
        let mut rx = Receiver::new(0);
        for (k, items) in cycles.iter().enumerate() {
            let cycle = start.wrapping_add(k as u16);
            let frames: VecDeque<Frame> = items
                .iter()
                .map(|it| match it {
                    Item::Node { src, offset } => node_frame(*src, *offset, cycle),
                    Item::Garbage { src, data } => Frame::new(SRC_IDS[*src], data).unwrap(),
                })
                .collect();
            let inp = rx.collect(
                &mut Queue(frames),
                Instant::now(),
                alive_of(cycle),
                SystemTime::now(),
                None,
                1.0e6,
            );
            // whatever was taken carries this cycle's values (offset 0), and was queued
            for (n, s) in inp.sensor.iter().enumerate() {
                if let Some(s) = s {
                    prop_assert!((s.force_n - 10.0 * n as f64).abs() < 1.0, "link {}: {s:?}", n + 1);
                    prop_assert!(s.position_m.abs() < 1e-6, "link {}: {s:?}", n + 1);
                    let queued = items.iter().any(|it| matches!(it, Item::Node { src, offset: 0 } if *src == n));
                    prop_assert!(queued);
                }
            }
            if let Some(h) = inp.hpu {
                prop_assert!((h.supply_pa - 5.0e6).abs() < 1e4, "{h:?}");
            }
            if let Some(v) = inp.valve {
                prop_assert_eq!(v.active, [true; 4]);
            }
        }
    }
}

/// Every key and table name of the example configuration.
fn config_names() -> BTreeSet<String> {
    EXAMPLE
        .lines()
        .filter_map(|l| {
            let l = l.trim();
            let name = if l.starts_with('[') {
                l.trim_matches(|c| c == '[' || c == ']')
            } else {
                l.split_once('=')?.0.trim()
            };
            (!name.is_empty() && !name.starts_with('#')).then(|| name.to_string())
        })
        .collect()
}

/// One random edit of the example.
#[derive(Debug, Clone)]
enum Mutation {
    DropLine(usize),
    DuplicateLine(usize),
    SwapLines(usize, usize),
    /// Replace the value of the line's `key = value` with this text.
    Value(usize, String),
    Truncate(usize),
    Insert(usize, String),
}

fn wild_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| format!("{v:?}")),
        any::<i64>().prop_map(|v| v.to_string()),
        prop::sample::select(vec![
            "nan",
            "inf",
            "-inf",
            "0",
            "-0.0",
            "1e308",
            "-1",
            "true",
            "\"off\"",
            "\"\"",
            "\"arc\"",
            "\"spring\"",
            "[]",
            "[1, 2]",
            "[1.0, 2.0, 3.0, 4.0, 5.0]",
            "{}",
            "\"/dev/zero\"",
            "\"vcuuv\"",
            "1.5e-9",
            "400",
            "400.0001",
        ])
        .prop_map(str::to_string),
        "[ -~]{0,12}",
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let lines = EXAMPLE.lines().count();
    prop_oneof![
        1 => (0..lines).prop_map(Mutation::DropLine),
        1 => (0..lines).prop_map(Mutation::DuplicateLine),
        1 => (0..lines, 0..lines).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        4 => (0..lines, wild_value()).prop_map(|(l, v)| Mutation::Value(l, v)),
        1 => (0..EXAMPLE.len()).prop_map(Mutation::Truncate),
        1 => (0..lines, "[ -~]{0,20}").prop_map(|(l, t)| Mutation::Insert(l, t)),
    ]
}

fn mutate(text: &str, ms: &[Mutation]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for m in ms {
        let n = lines.len();
        if n == 0 {
            break;
        }
        match m {
            Mutation::DropLine(i) => {
                lines.remove(i % n);
            }
            Mutation::DuplicateLine(i) => {
                let l = lines[i % n].clone();
                lines.insert(i % n, l);
            }
            Mutation::SwapLines(a, b) => lines.swap(a % n, b % n),
            Mutation::Value(i, v) => {
                let l = &mut lines[i % n];
                if let Some((k, _)) = l.split_once('=') {
                    *l = format!("{k}= {v}");
                }
            }
            Mutation::Truncate(at) => {
                let joined = lines.join("\n");
                let mut at = at % joined.len().max(1);
                while !joined.is_char_boundary(at) {
                    at -= 1;
                }
                lines = joined[..at].lines().map(str::to_string).collect();
            }
            Mutation::Insert(i, t) => lines.insert(i % n, t.clone()),
        }
    }
    lines.join("\n")
}

proptest! {
    #![proptest_config(cases())]

    #[test]
    fn a_mutated_configuration_parses_or_names_the_field_or_line(
        ms in prop::collection::vec(mutation(), 1..4),
    ) {
        let names = config_names();
        let text = mutate(EXAMPLE, &ms);
        match Config::from_toml(&text, "finforced.toml") {
            Ok(cfg) => {
                // a valid file builds, or the controller design names what it refuses
                if let Err(e) = Params::build(&cfg) {
                    let msg = e.to_string();
                    prop_assert!(names.iter().any(|k| msg.contains(k.as_str())) || msg.contains("plant"), "{msg}");
                }
            }
            Err(ConfigError::Parse { message, .. }) => {
                prop_assert!(message.contains("line ") || names.iter().any(|k| message.contains(k.as_str())), "{message}");
            }
            Err(ConfigError::Invalid { err, .. }) => {
                let msg = err.to_string();
                prop_assert!(names.iter().any(|k| msg.contains(k.as_str())), "{msg}");
            }
            Err(e @ ConfigError::Read { .. }) => prop_assert!(false, "{e}"),
        }
    }
}

fn wild_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => -100.0f64..100.0,
        1 => -1.0e5f64..1.0e5,
        1 => any::<f64>(),
        1 => prop::sample::select(vec![0.0, -0.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 20_000.0, 1.0]),
    ]
}

fn request() -> impl Strategy<Value = CommandRequest> {
    (
        prop_oneof![
            Just(finforce::ipc::command_service::COMMAND_VERSION),
            any::<u32>()
        ],
        prop_oneof![4 => 1u8..=6, 1 => any::<u8>()],
        prop_oneof![4 => 0u8..=5, 1 => any::<u8>()],
        prop_oneof![Just(0xFFu8), 0u8..=4, any::<u8>()],
        prop_oneof![Just(0xFFu8), 0u8..=5, any::<u8>()],
        prop_oneof![4 => 0u32..0x200, 1 => any::<u32>()],
        prop::array::uniform9(wild_f64()),
    )
        .prop_map(
            |(version, kind, link, mode, controller, present, values)| CommandRequest {
                version,
                kind,
                link,
                mode,
                controller,
                present,
                values,
                ..CommandRequest::default()
            },
        )
}

/// Every field `c` names has its value in `new`, and nothing else differs from `old`.
fn applied_whole(c: &Command, old: &Config, new: &Config) -> Result<(), TestCaseError> {
    let mut expect = old.clone();
    match c {
        Command::SetLink { link, change } => {
            let LinkChange {
                mode,
                controller,
                ks_n_per_m,
                x0_mm,
                x0_amp_mm,
                x0_freq_hz,
                force_n,
                position_mm,
                x0,
            } = *change;
            let l = &mut expect.link[*link];
            if let Some(m) = mode {
                l.mode = m;
            }
            if let Some(k) = controller {
                l.controller = k;
            }
            for (dst, v) in [
                (&mut l.ks_n_per_m, ks_n_per_m),
                (&mut l.x0_mm, x0_mm),
                (&mut l.x0_amp_mm, x0_amp_mm),
                (&mut l.x0_freq_hz, x0_freq_hz),
                (&mut l.force_n, force_n),
                (&mut l.position_mm, position_mm),
            ] {
                if let Some(v) = v {
                    prop_assert!(v.is_finite(), "a non-finite value was accepted");
                    *dst = v;
                }
            }
            if let Some(r) = x0 {
                l.x0 = r;
                if r == finforce::control::spring::RestPoint::Swim {
                    l.x0_amp_mm = x0_amp_mm.unwrap_or(0.0);
                    l.x0_freq_hz = x0_freq_hz.unwrap_or(0.0);
                }
            }
        }
        Command::Swim(SwimChange {
            freq_hz,
            amp_deg,
            phase_deg,
        }) => {
            if let Some(f) = freq_hz {
                expect.swim.freq_hz = *f;
            }
            for n in 0..4 {
                if let Some(a) = amp_deg[n] {
                    expect.swim.amp_deg[n] = a;
                }
                if let Some(p) = phase_deg[n] {
                    expect.swim.phase_deg[n] = p;
                }
            }
        }
        Command::Ident { link, exp } => {
            let l = &mut expect.link[*link];
            let x = &exp.excitation;
            for v in [
                x.amp,
                x.f0_hz,
                x.f1_hz,
                x.step_s,
                x.duration_s,
                exp.max_excursion_mm,
            ]
            .into_iter()
            .chain(x.amp_f1)
            {
                prop_assert!(v.is_finite(), "a non-finite value was accepted");
            }
            l.ident = Some(finforce::daemon::ident::IdentConfig {
                then: l.mode,
                ..*exp
            });
            l.mode = finforce::contract::LinkMode::Ident;
        }
        Command::Estimates { link, est } => {
            let (e, i) = (&est.hydraulics, &est.identified);
            for v in [e.area_m2, e.kt, e.ps_pa, e.volume_m3, e.bulk_modulus_pa]
                .into_iter()
                .chain(i.dead_zone)
                .chain(i.spool_hz)
                .chain(i.spool_damping)
                .chain(i.coulomb_n)
            {
                prop_assert!(v.is_finite(), "a non-finite value was accepted");
            }
            expect.link[*link].estimates = Some(*est);
        }
        _ => prop_assert!(false, "{c} changed the configuration"),
    }
    prop_assert_eq!(&expect, new);
    Ok(())
}

proptest! {
    #![proptest_config(cases())]

    #[test]
    fn a_random_command_applies_whole_or_is_refused_whole(req in request()) {
        let running = Config::from_toml(EXAMPLE, "finforced.toml").unwrap();
        let Ok(cmd) = req.decode() else {
            return Ok(());
        };
        // value bits beyond the kind's fields are refused, not ignored
        let fields = match req.kind {
            1 => 6,
            5 => 7,
            _ => 9,
        };
        let with_values = matches!(req.kind, 1 | 2 | 5 | 6);
        prop_assert!(!with_values || req.present >> fields == 0, "{req:?}");
        // what decodes is what finctl would have sent
        // (compared as text: a NaN value is the same NaN)
        let again = CommandRequest::encode(&cmd).decode();
        prop_assert_eq!(format!("{again:?}"), format!("{:?}", Ok::<_, ()>(cmd)));
        match cmd.decide(&running) {
            Ok(Some(p)) => {
                applied_whole(&cmd, &running, &p.config)?;
                prop_assert!(p.config.validate().is_ok());
            }
            Ok(None) => {
                let no_config = matches!(cmd, Command::EStop | Command::Reset { .. });
                prop_assert!(no_config, "{}", cmd);
            }
            // refused: the running configuration is the caller's, untouched (decide takes it
            // by reference); the reason is not empty
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }
}
