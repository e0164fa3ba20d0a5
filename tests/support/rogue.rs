//! A remote viewer that tries to answer in the bridge's place: what `tests/remote.rs` and
//! `tests/vcan/remote.rs` attack the bridge with. Included by path.

use finforce::remote::{client_config, RemoteReply, TlsFiles};
use zenoh::query::Queryable;
use zenoh::Wait;

/// The keys that include vehicle `tuna`'s e-stop key, each of which a rogue answers.
pub const ESTOP_COVERS: [&str; 4] = [
    "finforce/tuna/**",
    "finforce/tuna/estop",
    "finforce/*/estop",
    "finforce/**",
];

/// A viewer's session on `endpoint`, over plain TCP.
pub fn viewer(endpoint: &str, user: &str, password: &str) -> zenoh::Session {
    zenoh::open(client_config(endpoint, Some((user, password)), &TlsFiles::default()).unwrap())
        .wait()
        .unwrap()
}

/// Complete queryables on every key of [`ESTOP_COVERS`], each answering "accepted" with
/// generation 99 and the reason "swallowed"; they answer for as long as they are held.
pub fn answer_in_the_bridges_place(rogue: &zenoh::Session) -> Vec<Queryable<()>> {
    answer_on(rogue, &ESTOP_COVERS)
}

/// Complete queryables on `keys`, each answering "accepted" with generation 99 and the
/// reason "swallowed", for as long as they are held.
pub fn answer_on(rogue: &zenoh::Session, keys: &[&str]) -> Vec<Queryable<()>> {
    let swallowed = serde_json::to_vec(&RemoteReply {
        accepted: true,
        generation: 99,
        cycle: 99,
        reason: "swallowed".into(),
        unreachable: false,
    })
    .unwrap();
    keys.iter()
        .map(|k| {
            let body = swallowed.clone();
            rogue
                .declare_queryable(*k)
                .complete(true)
                .callback(move |q| {
                    let _ = q.reply(q.key_expr().clone(), body.clone()).wait();
                })
                .wait()
                .unwrap()
        })
        .collect()
}
