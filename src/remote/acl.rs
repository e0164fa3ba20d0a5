//! The bridge's zenoh access control and its users file: who may do what on a vehicle's
//! router. It fails closed: `default_permission` is deny, and each right is an explicit
//! allow for a key that *includes* the message's key (zenoh's rule), so a wide selector such
//! as `finforce/V/*` or `finforce/**` matches no allow and is dropped.
//!
//! Subjects: every remote session (a client, or a router linked with `--connect`, with or
//! without a user name) is a viewer; the users named in `--operators` are operators too; the
//! linked routers named in `--fleet` (their user name, or their certificate's common name)
//! relay too.
//! - viewers: subscribe to `state` and `heartbeat`, follow and query `alive`, query `estop`;
//!   receive what those carry;
//! - operators: also query their own `command/USER` and receive its reply;
//! - fleet routers: also speak for the other vehicles behind them (put their states and
//!   heartbeats, declare their tokens, answer their e-stops) and hear what is asked of them;
//!   nobody else may, so a viewer cannot pose as another vehicle either;
//! - nobody remote may put, delete, reply, or declare a queryable or liveliness token under
//!   this vehicle's own `finforce/V/**`, and no query under it leaves this router: only the
//!   bridge's own session (not a transport face, so outside the ACL) answers for V.
//!
//! The users file is zenoh's user/password dictionary, read here as zenoh reads it (the first
//! `:` splits; user and password trimmed), so that an `--operators` name means the user zenoh
//! authenticates.
//!
//! Constraints: built once at the bridge's start; no state.

use std::os::unix::fs::MetadataExt;
use std::path::Path;

use serde_json::{json, Value};

use super::{key, RemoteError};

/// One rule: `(id, permission, flow, messages, keys)`.
type Rule = (
    &'static str,
    &'static str,
    &'static str,
    Vec<&'static str>,
    Vec<String>,
);

/// The rule sets of a vehicle's router.
fn rules(vehicle: &str) -> Vec<Rule> {
    let mut rules = viewer_rules();
    rules.extend(fleet_rules());
    rules.extend(own_rules(vehicle));
    // what every operator receives: the command queryable and its replies (an operator
    // queries only its own key: `operator_rule`)
    rules.push((
        "command-replies",
        "allow",
        "egress",
        vec!["reply", "declare_queryable"],
        vec![key(vehicle, "command/*")],
    ));
    rules
}

/// Key `what` of any vehicle: `finforce/*/WHAT`.
fn any(what: &str) -> String {
    format!("finforce/*/{what}")
}

/// Every vehicle's state and heartbeat keys.
fn feeds() -> Vec<String> {
    vec![any("state"), any("heartbeat")]
}

/// What a viewer asks of this router and what it receives.
fn viewer_rules() -> Vec<Rule> {
    vec![
        // what a viewer asks of this router
        (
            "watch",
            "allow",
            "ingress",
            vec!["declare_subscriber"],
            feeds(),
        ),
        (
            "follow",
            "allow",
            "ingress",
            vec!["declare_liveliness_subscriber", "liveliness_query"],
            vec![any("alive")],
        ),
        (
            "estop",
            "allow",
            "ingress",
            vec!["query"],
            vec![any("estop")],
        ),
        // what it receives
        ("feeds", "allow", "egress", vec!["put"], feeds()),
        (
            "alive",
            "allow",
            "egress",
            vec!["liveliness_token"],
            vec![any("alive")],
        ),
        (
            "estop-replies",
            "allow",
            "egress",
            vec!["reply", "declare_queryable"],
            vec![any("estop")],
        ),
    ]
}

/// A fleet router relays another vehicle's keys both ways (`FLEET_RULES`).
fn fleet_rules() -> Vec<Rule> {
    vec![
        ("fleet-feeds", "allow", "ingress", vec!["put"], feeds()),
        (
            "fleet-alive",
            "allow",
            "ingress",
            vec!["liveliness_token"],
            vec![any("alive")],
        ),
        (
            "fleet-estop",
            "allow",
            "ingress",
            vec!["declare_queryable", "reply"],
            vec![any("estop")],
        ),
        (
            "fleet-watch",
            "allow",
            "egress",
            vec!["declare_subscriber"],
            feeds(),
        ),
        (
            "fleet-follow",
            "allow",
            "egress",
            vec!["declare_liveliness_subscriber", "liveliness_query"],
            vec![any("alive")],
        ),
        (
            "fleet-query",
            "allow",
            "egress",
            vec!["query"],
            vec![any("estop")],
        ),
    ]
}

/// Nobody remote speaks for this vehicle, nor hears its queries (`OWN_DENIES`).
fn own_rules(vehicle: &str) -> Vec<Rule> {
    let own = vec![format!("finforce/{vehicle}/**")];
    vec![
        (
            "own-keys",
            "deny",
            "ingress",
            vec![
                "put",
                "delete",
                "reply",
                "declare_queryable",
                "liveliness_token",
            ],
            own.clone(),
        ),
        (
            "own-queries",
            "deny",
            "egress",
            vec!["query", "liveliness_query"],
            own,
        ),
    ]
}

/// The rules that keep every remote from speaking for this vehicle or hearing its queries.
const OWN_DENIES: [&str; 2] = ["own-keys", "own-queries"];

/// The fleet routers' rule ids.
const FLEET_RULES: [&str; 6] = [
    "fleet-feeds",
    "fleet-alive",
    "fleet-estop",
    "fleet-watch",
    "fleet-follow",
    "fleet-query",
];

/// The rule ids every operator shares; every other shared rule applies to every remote
/// subject.
const OPERATOR_RULES: [&str; 1] = ["command-replies"];

/// Operator `user`'s own right: a query of its own command key, `finforce/V/command/USER`,
/// so that the bridge knows who sent a command by the key it came on.
fn operator_rule(vehicle: &str, user: &str) -> Value {
    json!({
        "id": operator_rule_id(user),
        "permission": "allow",
        "flows": ["ingress"],
        "messages": ["query"],
        "key_exprs": [command_key(vehicle, user)],
    })
}

/// The id of operator `user`'s rule (a prefix no shared rule's id has).
fn operator_rule_id(user: &str) -> String {
    format!("operator-command-{user}")
}

/// Operator `user`'s command key on vehicle `vehicle`.
pub fn command_key(vehicle: &str, user: &str) -> String {
    key(vehicle, &format!("command/{user}"))
}

/// An operator's name must be one key chunk and fit a request's origin: letters, digits,
/// `-`, `_`, `.`, `@` (not first: zenoh takes such a chunk verbatim, and `command/*` would not
/// match it), at most [`ORIGIN_LEN`](crate::ipc::command_service::ORIGIN_LEN) bytes.
pub fn check_operator(user: &str) -> Result<&str, RemoteError> {
    let ok = !user.is_empty()
        && !user.starts_with('@')
        && user.len() <= crate::ipc::command_service::ORIGIN_LEN
        && user
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.@".contains(c));
    if ok {
        Ok(user)
    } else {
        Err(RemoteError::Credentials {
            what: format!(
                "--operators {user:?}: an operator's name is 1-{} letters, digits, '-', '_', \
                 '.' or '@', not starting with '@' (it names the operator's command key)",
                crate::ipc::command_service::ORIGIN_LEN
            ),
        })
    }
}

/// zenoh's `access_control` for vehicle `vehicle`'s router: default deny, viewers' rights for
/// every remote subject, the command for `operators` (user names zenoh authenticated), the
/// relay of other vehicles' keys for `fleet` (linked routers' user names or certificate
/// common names).
pub fn access_control(vehicle: &str, operators: &[String], fleet: &[String]) -> Value {
    let rules = rules(vehicle);
    let viewer_ids: Vec<&str> = rules
        .iter()
        .map(|r| r.0)
        .filter(|id| !OPERATOR_RULES.contains(id) && !FLEET_RULES.contains(id))
        .collect();
    let mut rules_json: Vec<Value> = rules
        .iter()
        .map(|(id, permission, flow, messages, keys)| {
            json!({
                "id": id,
                "permission": permission,
                "flows": [flow],
                "messages": messages,
                "key_exprs": keys,
            })
        })
        .collect();
    // a subject with no property matches every session, whichever way it arrived
    let mut subjects = vec![json!({ "id": "remote" })];
    let mut policies = vec![json!({ "rules": viewer_ids, "subjects": ["remote"] })];
    // zenoh lets a deny win over an allow only within one subject (any subject that allows
    // lets a message through): every subject's policy carries the vehicle's own denies
    let with_denies = |rules: Vec<String>| {
        let mut r = rules;
        r.extend(OWN_DENIES.iter().map(|d| d.to_string()));
        r
    };
    if !operators.is_empty() {
        subjects.push(json!({ "id": "operators", "usernames": operators }));
        let rules = with_denies(OPERATOR_RULES.iter().map(|r| r.to_string()).collect());
        policies.push(json!({ "rules": rules, "subjects": ["operators"] }));
    }
    if !fleet.is_empty() {
        subjects.push(json!({ "id": "fleet-users", "usernames": fleet }));
        subjects.push(json!({ "id": "fleet-certs", "cert_common_names": fleet }));
        let rules = with_denies(FLEET_RULES.iter().map(|r| r.to_string()).collect());
        policies.push(json!({ "rules": rules, "subjects": ["fleet-users", "fleet-certs"] }));
    }
    for (i, user) in operators.iter().enumerate() {
        let subject = format!("operator-{i}");
        rules_json.push(operator_rule(vehicle, user));
        subjects.push(json!({ "id": subject, "usernames": [user] }));
        let rules = with_denies(vec![operator_rule_id(user)]);
        policies.push(json!({ "rules": rules, "subjects": [subject] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules_json,
        "subjects": subjects,
        "policies": policies,
    })
}

/// The user names of a zenoh user/password dictionary (`user:password` per line), as zenoh
/// reads them: split at the first `:`, user and password trimmed, neither empty, each user
/// once. The file must be a regular file that nobody but its owner can read or write.
pub fn read_users(file: &Path) -> Result<Vec<String>, RemoteError> {
    let shown = file.display();
    let bad = |what: String| RemoteError::Credentials { what };
    let meta = std::fs::metadata(file).map_err(|e| bad(format!("--users {shown}: {e}")))?;
    if meta.is_file() && meta.mode() & 0o077 != 0 {
        return Err(bad(format!(
            "--users {shown}: mode {:04o} lets others than its owner read or change the \
             passwords: chmod 600 {shown}",
            meta.mode() & 0o7777
        )));
    }
    let text = crate::files::read_text(file).map_err(|e| bad(format!("--users {shown}: {e}")))?;
    let mut names: Vec<String> = vec![];
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let at = |why: &str| bad(format!("--users {shown} line {}: {why}", i + 1));
        let (u, p) = line
            .split_once(':')
            .ok_or_else(|| at("not user:password"))?;
        let (u, p) = (u.trim(), p.trim());
        if u.is_empty() || p.is_empty() {
            return Err(at("not user:password (an empty user or password)"));
        }
        if names.iter().any(|n| n == u) {
            return Err(at(&format!(
                "user {u:?} again (zenoh keeps only one password)"
            )));
        }
        names.push(u.to_string());
    }
    if names.is_empty() {
        return Err(bad(format!("--users {shown}: no user:password line")));
    }
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn private(f: &Path, text: &str) {
        std::fs::write(f, text).unwrap();
        std::fs::set_permissions(f, std::fs::Permissions::from_mode(0o600)).unwrap();
    }

    #[test]
    fn users_are_read_as_zenoh_reads_them() {
        let dir = std::env::temp_dir().join(format!("finforce-acl-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("users");
        private(&f, "op:secret\n  bob :pw \nview: a:b\n");
        assert_eq!(read_users(&f).unwrap(), ["op", "bob", "view"]);
        for (text, why) in [
            ("op\n", "line 1: not user:password"),
            (" :pw\n", "line 1: not user:password"),
            ("op: \n", "line 1: not user:password"),
            ("op:a\nop :b\n", "line 2: user \"op\" again"),
            ("\n\n", "no user:password line"),
        ] {
            private(&f, text);
            let e = read_users(&f).unwrap_err().to_string();
            assert!(e.contains(why) && e.contains("--users"), "{text:?}: {e}");
        }
        private(&f, "op:secret\n");
        for mode in [0o640, 0o604, 0o620] {
            std::fs::set_permissions(&f, std::fs::Permissions::from_mode(mode)).unwrap();
            let e = read_users(&f).unwrap_err().to_string();
            assert!(
                e.contains(&format!("mode {mode:04o}")) && e.contains("chmod 600"),
                "{e}"
            );
        }
        let e = read_users(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(read_users(&f).unwrap_err().to_string().contains("--users"));
    }

    #[test]
    fn the_acl_denies_by_default_and_gives_the_command_to_operators_only() {
        let acl = access_control("tuna", &["op".to_string()], &[]);
        assert_eq!(acl["default_permission"], "deny");
        let rules = acl["rules"].as_array().unwrap();
        let rule = |id: &str| rules.iter().find(|r| r["id"] == id).unwrap().clone();
        // an operator queries its own key only; every operator receives the replies
        assert_eq!(
            rule("operator-command-op")["key_exprs"],
            json!(["finforce/tuna/command/op"])
        );
        assert_eq!(rule("operator-command-op")["messages"], json!(["query"]));
        assert_eq!(
            rule("command-replies")["key_exprs"],
            json!(["finforce/tuna/command/*"])
        );
        // no allow rule names a command key but the operators'
        for r in rules.iter().filter(|r| r["permission"] == "allow") {
            let id = r["id"].as_str().unwrap();
            let command = r["key_exprs"].to_string().contains("command");
            assert_eq!(
                command,
                OPERATOR_RULES.contains(&id) || id == "operator-command-op",
                "{r}"
            );
        }
        assert_eq!(rule("own-keys")["key_exprs"], json!(["finforce/tuna/**"]));
        let policies = acl["policies"].as_array().unwrap();
        assert_eq!(policies[1]["subjects"], json!(["operators"]));
        assert_eq!(acl["subjects"][1]["usernames"], json!(["op"]));
        assert_eq!(
            policies[2]["rules"],
            json!(["operator-command-op", "own-keys", "own-queries"])
        );
        // every subject that allows something also carries the vehicle's own denies
        for p in policies {
            let r = p["rules"].as_array().unwrap();
            assert!(
                r.contains(&json!("own-keys")) && r.contains(&json!("own-queries")),
                "{p}"
            );
        }
        assert_eq!(acl["subjects"][2]["usernames"], json!(["op"]));
        for bad in ["", "a/b", "a*", "$x", "x?y", "é", "@op", &"a".repeat(33)] {
            assert!(check_operator(bad).is_err(), "{bad:?}");
        }
        assert_eq!(check_operator("op.one-2@ship").unwrap(), "op.one-2@ship");
        // nobody relays another vehicle's keys but a named fleet router
        let viewers = &policies[0]["rules"];
        for id in FLEET_RULES {
            assert!(!viewers.as_array().unwrap().contains(&json!(id)), "{id}");
        }
        let acl = access_control("tuna", &[], &["salmon".into()]);
        let p = acl["policies"].as_array().unwrap();
        let mut fleet_rules: Vec<&str> = FLEET_RULES.to_vec();
        fleet_rules.extend(OWN_DENIES);
        assert_eq!(p[1]["rules"], json!(fleet_rules));
        assert_eq!(acl["subjects"][1]["usernames"], json!(["salmon"]));
        assert_eq!(acl["subjects"][2]["cert_common_names"], json!(["salmon"]));
        // without operators: viewers only
        let acl = access_control("tuna", &[], &[]);
        assert_eq!(acl["policies"].as_array().unwrap().len(), 1);
        assert_eq!(acl["subjects"].as_array().unwrap().len(), 1);
        // zenoh takes it
        let mut c = zenoh::Config::default();
        c.insert_json5(
            "access_control",
            &access_control("tuna", &["op".into()], &["salmon".into()]).to_string(),
        )
        .unwrap();
    }
}
