//! finlog: the state logger. Not built yet: issue #5 fills it; until then it says so and exits 2.

fn main() -> std::process::ExitCode {
    eprintln!("finlog: the state logger is not implemented yet (issue #5); finsim run is the offline simulator");
    std::process::ExitCode::from(2)
}
