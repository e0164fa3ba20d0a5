//! Generates the CAN message codecs from `can-dbc/finforce.dbc` (dbc-codegen) and a table of
//! every message's identifier, length and rate (the `FinRateHz` attribute) for the bus-load
//! figure. Nothing on the bus is packed by hand.

use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::PathBuf;

const DBC: &str = "can-dbc/finforce.dbc";

fn main() {
    println!("cargo:rerun-if-changed={DBC}");
    println!("cargo:rerun-if-changed=build.rs");
    let text = fs::read_to_string(DBC).expect("read can-dbc/finforce.dbc");
    let out = PathBuf::from(env::var("OUT_DIR").expect("OUT_DIR"));
    dbc_codegen::Config::builder()
        .dbc_name("finforce.dbc")
        .dbc_content(&text)
        .impl_debug(dbc_codegen::FeatureConfig::Always)
        .impl_error(dbc_codegen::FeatureConfig::Always)
        .allow_dead_code(true)
        .build()
        .write_to_file(out.join("messages.rs"))
        .expect("dbc-codegen");
    fs::write(out.join("bus_table.rs"), bus_table(&text)).expect("write bus_table.rs");
}

/// `pub const MESSAGES: [MessageInfo; N]` from the DBC's messages and `FinRateHz` attributes.
fn bus_table(text: &str) -> String {
    let dbc = can_dbc::Dbc::try_from(text).expect("parse finforce.dbc");
    let default_rate = dbc
        .attribute_defaults
        .iter()
        .find(|d| d.name == "FinRateHz")
        .and_then(|d| attr_int(&d.value))
        .expect("BA_DEF_DEF_ FinRateHz");
    let mut rows = String::new();
    for m in &dbc.messages {
        let id = match m.id {
            can_dbc::MessageId::Standard(id) => u32::from(id),
            can_dbc::MessageId::Extended(_) => panic!("{}: standard identifiers only", m.name),
        };
        let rate = dbc
            .attribute_values_message
            .iter()
            .find(|a| a.name == "FinRateHz" && a.message_id == m.id)
            .and_then(|a| attr_int(&a.value))
            .unwrap_or(default_rate);
        writeln!(
            rows,
            "    MessageInfo {{ name: {:?}, id: 0x{id:03X}, dlc: {}, rate_hz: {rate} }},",
            m.name, m.size
        )
        .unwrap();
    }
    format!(
        "/// Every message of the DBC, in DBC order.\npub const MESSAGES: [MessageInfo; {}] = [\n{rows}];\n",
        dbc.messages.len()
    )
}

fn attr_int(v: &can_dbc::AttributeValue) -> Option<u32> {
    match v {
        can_dbc::AttributeValue::Uint(x) => u32::try_from(*x).ok(),
        can_dbc::AttributeValue::Int(x) => u32::try_from(*x).ok(),
        can_dbc::AttributeValue::Double(x) => Some(*x as u32),
        _ => None,
    }
}
