//! The offline simulator behind `finsim run`: named scenarios, the closed loop without CAN,
//! metrics, and CSV/PNG output.

pub mod closed_loop;
pub mod config_run;
pub mod contact_run;
pub mod fit;
pub mod ident_run;
pub mod log_replay;
pub mod metrics;
pub mod output;
pub mod over_can;
pub mod ringing;
pub mod scenario;
pub mod sweep;
pub mod tail;

pub use closed_loop::{run, run_on, Run, SimError};
pub use metrics::{Metrics, Sample};
pub use scenario::Scenario;
