//! The CAN protocol against its source, `can-dbc/finforce.dbc`: the DBC parses with the
//! `can-dbc` crate, its resolutions are the codec's, and golden candump lines (computed
//! independently of this crate: bytes by hand from the DBC layout, CRC-8/SAE-J1850 by a
//! separate script) decode to the quoted values and encode back to the same bytes.

use can_dbc::{Dbc, MessageId};
use finforce::can::codec::{
    self, check_alive, id, DaemonState, Heartbeat, Hpu, Sensor, SensorStatus, Sync, ValveCmd,
    ValveStatus, WireMode,
};
use finforce::can::{busload, decode, encode, Frame, Msg, RxError};

const DBC_TEXT: &str = include_str!("../can-dbc/finforce.dbc");

fn dbc() -> Dbc {
    Dbc::try_from(DBC_TEXT).expect("finforce.dbc parses")
}

fn num(v: can_dbc::NumericValue) -> f64 {
    match v {
        can_dbc::NumericValue::Uint(x) => x as f64,
        can_dbc::NumericValue::Int(x) => x as f64,
        can_dbc::NumericValue::Double(x) => x,
    }
}

fn signal<'a>(dbc: &'a Dbc, msg: u16, name: &str) -> &'a can_dbc::Signal {
    dbc.messages
        .iter()
        .find(|m| m.id == MessageId::Standard(msg))
        .unwrap_or_else(|| panic!("message 0x{msg:03X}"))
        .signals
        .iter()
        .find(|s| s.name == name)
        .unwrap_or_else(|| panic!("signal {name}"))
}

#[test]
fn every_dbc_message_is_in_the_codec_and_standard() {
    let dbc = dbc();
    let mut ids: Vec<u16> = dbc
        .messages
        .iter()
        .map(|m| match m.id {
            MessageId::Standard(i) => i,
            MessageId::Extended(_) => panic!("{} is extended", m.name),
        })
        .collect();
    ids.sort();
    let mut ours = id::ALL.to_vec();
    ours.sort();
    assert_eq!(ids, ours);
    for m in &dbc.messages {
        let raw = m.id.raw() as u16;
        assert_eq!(codec::dlc_of(raw), Some(m.size as usize), "{}", m.name);
        assert!(m.size <= 8, "{}: classic CAN", m.name);
    }
}

#[test]
fn every_cycle_frame_ends_in_crc_and_carries_alive() {
    // "the Crc signal is always the last byte"
    let dbc = dbc();
    for m in &dbc.messages {
        let crc = m.signals.iter().find(|s| s.name == "Crc").expect("Crc");
        assert_eq!(crc.start_bit, 8 * (m.size - 1), "{}", m.name);
        assert_eq!(crc.size, 8);
        if m.name != "SYNC" {
            let a = m.signals.iter().find(|s| s.name == "Alive").expect("Alive");
            assert_eq!(a.size, 4, "{}", m.name);
        }
    }
    let global = dbc.comments.iter().find_map(|c| match c {
        can_dbc::Comment::Plain { comment } => Some(comment.clone()),
        _ => None,
    });
    let global = global.expect("network comment");
    assert!(global.contains("CRC-8/SAE-J1850 (poly 0x1D, init 0xFF"));
}

#[test]
fn resolutions_and_units_are_the_codecs() {
    let dbc = dbc();
    // SG_ Force : 0|16@1- (0.25,0) [-4000|4000] "N" FINFORCED
    let f = signal(&dbc, 0x103, "Force");
    assert_eq!((f.factor, f.unit.as_str()), (codec::FORCE_LSB_N, "N"));
    assert_eq!((num(f.min), num(f.max)), (-4000.0, 4000.0));
    // SG_ Position : 16|16@1- (0.001,0) [-25|25] "mm" FINFORCED
    let p = signal(&dbc, 0x101, "Position");
    assert_eq!(
        (p.factor * 1e-3, p.unit.as_str()),
        (codec::POSITION_LSB_M, "mm")
    );
    // SG_ Spool1 : 0|16@1- (3.0518509475997192E-005,0) [-1|1] "" VALVE_DRIVER
    let s = signal(&dbc, 0x0A0, "Spool1");
    assert!((s.factor * codec::SPOOL_FULL_SCALE - 1.0).abs() < 1e-15);
    // SG_ SupplyPressure : 0|16@1+ (1,0) [0|20000] "kPa" FINFORCED
    let h = signal(&dbc, 0x110, "SupplyPressure");
    assert_eq!(
        (h.factor * 1e3, h.unit.as_str()),
        (codec::SUPPLY_LSB_PA, "kPa")
    );
    assert_eq!(num(h.max) * 1e3, 20.0e6);
}

#[test]
fn value_tables_are_the_codecs_enums() {
    // VAL_ 1793 State 0 "Init" 1 "Running" 2 "Fault" 3 "EStop" 4 "Stopping" ;
    // VAL_ 1793 Mode1 0 "Off" 1 "Position" 2 "Force" 3 "Spring" ;
    let dbc = dbc();
    let table = |sig: &str| -> Vec<(i64, String)> {
        dbc.value_descriptions
            .iter()
            .find_map(|v| match v {
                can_dbc::ValueDescription::Signal {
                    message_id,
                    name,
                    value_descriptions,
                } if *message_id == MessageId::Standard(0x701) && name == sig => Some(
                    value_descriptions
                        .iter()
                        .map(|d| (d.id, d.description.clone()))
                        .collect(),
                ),
                _ => None,
            })
            .unwrap_or_else(|| panic!("VAL_ {sig}"))
    };
    let states = [
        DaemonState::Init,
        DaemonState::Running,
        DaemonState::Fault,
        DaemonState::EStop,
        DaemonState::Stopping,
    ];
    let t = table("State");
    for s in states {
        assert_eq!(t[s as usize], (s as i64, format!("{s:?}")));
    }
    let modes = [
        WireMode::Off,
        WireMode::Position,
        WireMode::Force,
        WireMode::Spring,
        WireMode::Ident,
    ];
    // VAL_ 1793 FaultCode 0 "None" 1 "SensorMissing" ... 13 "SensorStuck" ;
    let t = table("FaultCode");
    assert_eq!(t[0], (0, "None".to_string()));
    assert_eq!(t.len(), 1 + finforce::daemon::fault::FaultCode::ALL.len());
    for c in finforce::daemon::fault::FaultCode::ALL {
        assert_eq!(t[c as usize], (c as i64, format!("{c:?}")));
    }
    for sig in ["Mode1", "Mode2", "Mode3", "Mode4"] {
        let t = table(sig);
        assert_eq!(t.len(), modes.len(), "{sig}");
        for md in modes {
            assert_eq!(t[md as usize], (md as i64, format!("{md:?}")));
        }
    }
}

#[test]
fn bus_load_in_the_dbc_comment_is_the_computed_one() {
    let dbc = dbc();
    let text = match &dbc.comments[0] {
        can_dbc::Comment::Plain { comment } => comment.clone(),
        c => panic!("first comment is the network's: {c:?}"),
    };
    // "Total 391150 bit/s = 39.1 % of 1 Mbit/s (limit 50 %)"
    let bps = busload::bits_per_second();
    let pct = format!("{:.1} %", 100.0 * busload::load_fraction());
    assert!(
        text.contains(&format!("Total {bps} bit/s = {pct} of 1 Mbit/s")),
        "{bps} {pct}"
    );
    assert!(text.contains(&format!("total {} bits", busload::bits_per_cycle(400))));
    assert!(busload::load_fraction() <= 0.5);
    for m in busload::MESSAGES {
        let rate = if m.name == "FINFORCED_STATUS" {
            10
        } else {
            400
        };
        assert_eq!(m.rate_hz, rate, "{}", m.name);
    }
}

/// Golden frames: candump line, SI message, alive.
fn golden() -> Vec<(&'static str, Msg, u8)> {
    vec![
        (
            "080#3412C40997",
            Msg::Sync(Sync {
                cycle: 0x1234,
                period_s: 2.5e-3,
            }),
            4,
        ),
        (
            "103#4A132C10537F",
            Msg::Sensor(Sensor {
                link: 2,
                force_n: 1234.5,
                position_m: 4.14e-3,
                status: SensorStatus::OK,
            }),
            5,
        ),
        (
            "101#17FC2CCFF77E",
            Msg::Sensor(Sensor {
                link: 0,
                force_n: -250.25,
                position_m: -12.5e-3,
                status: SensorStatus {
                    force_overload: true,
                    ..SensorStatus::OK
                },
            }),
            15,
        ),
        (
            "110#4E203312",
            Msg::Hpu(Hpu {
                supply_pa: 8.27e6,
                pump_on: true,
                pressure_valid: true,
            }),
            3,
        ),
        (
            "0A0#0040018093DA",
            Msg::ValveCmd(ValveCmd {
                pair: 0,
                spool: [16384.0 / 32767.0, -1.0],
                enable: [true, true],
            }),
            9,
        ),
        (
            "0A1#0000FF7F0225",
            Msg::ValveCmd(ValveCmd {
                pair: 1,
                spool: [0.0, 1.0],
                enable: [false, true],
            }),
            0,
        ),
        (
            "0B0#0F07F3",
            Msg::ValveStatus(ValveStatus {
                wd_tripped: [true; 4],
                active: [false; 4],
            }),
            7,
        ),
        (
            "701#0100C922003C",
            Msg::Heartbeat(Heartbeat {
                state: DaemonState::Running,
                fault_code: 0,
                modes: [
                    WireMode::Position,
                    WireMode::Position,
                    WireMode::Spring,
                    WireMode::Position,
                ],
                link_fault: [false; 4],
                contact: [false; 4],
            }),
            2,
        ),
        // link 4 in contact (schema 8)
        (
            "701#0100C92208D4",
            Msg::Heartbeat(Heartbeat {
                state: DaemonState::Running,
                fault_code: 0,
                modes: [
                    WireMode::Position,
                    WireMode::Position,
                    WireMode::Spring,
                    WireMode::Position,
                ],
                link_fault: [false; 4],
                contact: [false, false, false, true],
            }),
            2,
        ),
        // 3-bit modes (schema 5): link 3 identifying, link 2 faulted, fault code 7
        (
            "701#2207085700D2",
            Msg::Heartbeat(Heartbeat {
                state: DaemonState::Fault,
                fault_code: 7,
                modes: [
                    WireMode::Off,
                    WireMode::Position,
                    WireMode::Ident,
                    WireMode::Spring,
                ],
                link_fault: [false, true, false, false],
                contact: [false; 4],
            }),
            5,
        ),
    ]
}

fn close(a: &Msg, b: &Msg) -> bool {
    match (a, b) {
        (Msg::Sensor(x), Msg::Sensor(y)) => {
            x.link == y.link
                && x.status == y.status
                && (x.force_n - y.force_n).abs() < 1e-9
                && (x.position_m - y.position_m).abs() < 1e-12
        }
        (Msg::ValveCmd(x), Msg::ValveCmd(y)) => {
            x.pair == y.pair
                && x.enable == y.enable
                && x.spool
                    .iter()
                    .zip(y.spool)
                    .all(|(p, q)| (p - q).abs() < 1e-12)
        }
        _ => a == b,
    }
}

#[test]
fn golden_frames_decode_to_their_values() {
    for (line, msg, alive) in golden() {
        let frame: Frame = line.parse().unwrap();
        let rx = decode(&frame).unwrap_or_else(|e| panic!("{line}: {e}"));
        assert!(close(&rx.msg, &msg), "{line}: {:?} != {msg:?}", rx.msg);
        assert_eq!(rx.alive, alive, "{line}");
    }
}

#[test]
fn golden_values_encode_to_their_frames() {
    for (line, msg, alive) in golden() {
        let frame = encode(&msg, alive).unwrap();
        assert_eq!(frame.to_string(), line);
    }
}

#[test]
fn sensor_encoding_rounds_to_the_dbc_resolution() {
    let s = |f: f64, x: f64| {
        Msg::Sensor(Sensor {
            link: 3,
            force_n: f,
            position_m: x,
            status: SensorStatus::OK,
        })
    };
    let f = encode(&s(100.12, 1.0000004e-3), 1).unwrap();
    match decode(&f).unwrap().msg {
        Msg::Sensor(r) => {
            assert_eq!(r.force_n, 100.0);
            assert!((r.position_m - 1.0e-3).abs() < 1e-15);
        }
        m => panic!("{m:?}"),
    }
}

#[test]
fn out_of_range_values_are_refused_on_send_and_on_receive() {
    let over = Msg::Sensor(Sensor {
        link: 1,
        force_n: 4000.5,
        position_m: 0.0,
        status: SensorStatus::OK,
    });
    assert!(matches!(
        encode(&over, 0),
        Err(codec::EncodeError::OutOfRange {
            signal: "Force",
            ..
        })
    ));
    let f = codec::encode_unchecked(&over, 0);
    assert!(matches!(
        decode(&f),
        Err(RxError::OutOfRange {
            id: 0x102,
            signal: "Force",
            ..
        })
    ));
    // raw -32768 is -1.00003: outside [-1|1]
    let f: Frame = "0A0#008000000004".parse().unwrap();
    let mut d = [0u8; 6];
    d[..5].copy_from_slice(&f.data()[..5]);
    d[5] = finforce::can::crc::frame_crc(0x0A0, &d[..5]);
    let f = Frame::new(0x0A0, &d).unwrap();
    assert!(matches!(
        decode(&f),
        Err(RxError::OutOfRange {
            signal: "Spool",
            ..
        })
    ));
    let v = Msg::ValveCmd(ValveCmd {
        pair: 2,
        spool: [0.0; 2],
        enable: [true; 2],
    });
    assert!(matches!(
        encode(&v, 0),
        Err(codec::EncodeError::BadIndex { index: 2, .. })
    ));
}

#[test]
fn every_check_has_its_own_error() {
    let good: Frame = "110#4E203312".parse().unwrap();
    let mut bad = good;
    bad.data_mut()[0] ^= 1;
    assert!(matches!(decode(&bad), Err(RxError::Crc { id: 0x110, .. })));
    let short = Frame::new(0x110, &good.data()[..3]).unwrap();
    assert!(matches!(
        decode(&short),
        Err(RxError::Length {
            len: 3,
            expected: 4,
            ..
        })
    ));
    let alien = Frame::new(0x123, &[0]).unwrap();
    assert!(matches!(
        decode(&alien),
        Err(RxError::UnknownId { id: 0x123 })
    ));
    assert_eq!(check_alive(0x110, 3, 3, Some(2)), Ok(()));
    assert_eq!(
        check_alive(0x110, 3, 4, Some(3)),
        Err(RxError::CounterFrozen {
            id: 0x110,
            alive: 3
        })
    );
    assert_eq!(
        check_alive(0x110, 5, 4, Some(3)),
        Err(RxError::CounterUnexpected {
            id: 0x110,
            expected: 4,
            got: 5
        })
    );
}
