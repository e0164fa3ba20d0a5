//! finforced: the real-time control daemon. Not built yet: issue #4 fills it; until then it says so and exits 2.

fn main() -> std::process::ExitCode {
    eprintln!("finforced: the real-time control daemon is not implemented yet (issue #4); finsim run is the offline simulator");
    std::process::ExitCode::from(2)
}
