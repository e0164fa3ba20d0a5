//! The zenoh configurations of a remote finctl (a client) and of the vehicle's bridge (a
//! router), built from the user's flags and checked before anything opens: endpoints
//! (`tcp/HOST:PORT` or `tls/HOST:PORT`), credentials, TLS files, and the bridge's exposure
//! rule: beyond loopback, and on any link to another router, only TLS with authenticated
//! users (`--users`).
//!
//! Constraints: built once at start; no I/O but checking that the named files exist.

use std::path::{Path, PathBuf};

use zenoh::Config;

use super::{acl, read_users, RemoteError};

/// The default endpoint a bridge listens on: loopback only.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// The TLS files of one side of a link (PEM).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TlsFiles {
    /// The CA that signed the other side's certificate: a remote finctl's check of the
    /// bridge; a bridge's check of its clients (mutual TLS) and of the routers it links to.
    pub ca: Option<PathBuf>,
    /// This side's certificate (the bridge's on its listeners; a client's for mutual TLS).
    pub cert: Option<PathBuf>,
    /// Its private key.
    pub key: Option<PathBuf>,
}

/// A checked endpoint.
#[derive(Debug, Clone, PartialEq)]
struct Endpoint {
    text: String,
    tls: bool,
    loopback: bool,
}

fn endpoint(flag: &'static str, text: &str) -> Result<Endpoint, RemoteError> {
    let bad = |why: &str| RemoteError::Endpoint {
        flag,
        text: text.into(),
        why: why.into(),
    };
    let (tls, rest) = match (text.strip_prefix("tcp/"), text.strip_prefix("tls/")) {
        (Some(r), _) => (false, r),
        (_, Some(r)) => (true, r),
        _ => return Err(bad("only tcp/ and tls/ are built in")),
    };
    let (host, port) = rest.rsplit_once(':').ok_or_else(|| bad("no :PORT"))?;
    if host.is_empty() || port.parse::<u16>().is_err() {
        return Err(bad("HOST:PORT with a port 0-65535"));
    }
    let bare = host.trim_start_matches('[').trim_end_matches(']');
    let loopback = bare == "localhost"
        || bare
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback());
    Ok(Endpoint {
        text: text.to_string(),
        tls,
        loopback,
    })
}

fn insert(c: &mut Config, key: &str, json5: &str) -> Result<(), RemoteError> {
    c.insert_json5(key, json5).map_err(|e| RemoteError::Zenoh {
        what: format!("zenoh configuration {key}"),
        why: e.to_string(),
    })
}

fn insert_str(c: &mut Config, key: &str, value: &str) -> Result<(), RemoteError> {
    insert(c, key, &serde_json::Value::from(value).to_string())
}

fn cred(what: String) -> RemoteError {
    RemoteError::Credentials { what }
}

/// A named file that must exist as a regular file.
fn file(flag: &str, p: &Path) -> Result<String, RemoteError> {
    match std::fs::metadata(p) {
        Ok(m) if m.is_file() => Ok(p.display().to_string()),
        Ok(_) => Err(cred(format!("{flag} {}: not a regular file", p.display()))),
        Err(e) => Err(cred(format!("{flag} {}: {e}", p.display()))),
    }
}

/// A certificate and its key, both or neither.
fn cert_and_key<'a>(
    tls: &'a TlsFiles,
    flags: (&str, &str),
) -> Result<Option<(&'a Path, &'a Path)>, RemoteError> {
    match (&tls.cert, &tls.key) {
        (Some(c), Some(k)) => Ok(Some((c, k))),
        (None, None) => Ok(None),
        (Some(_), None) => Err(cred(format!("{} needs {} too", flags.0, flags.1))),
        (None, Some(_)) => Err(cred(format!("{} needs {} too", flags.1, flags.0))),
    }
}

fn endpoints(c: &mut Config, key: &str, e: &[Endpoint]) -> Result<(), RemoteError> {
    let texts: Vec<&str> = e.iter().map(|e| e.text.as_str()).collect();
    insert(
        c,
        key,
        &serde_json::to_string(&texts).expect("strings serialise"),
    )
}

/// Bound the opening of a client's session (the link and zenoh's handshake) to `d`: a host
/// that accepts the connection and never answers is given up on then, not after zenoh's 10 s.
pub fn set_open_timeout(c: &mut Config, d: std::time::Duration) -> Result<(), RemoteError> {
    let ms = d.as_millis().clamp(1, u128::from(u32::MAX));
    insert(c, "transport/unicast/open_timeout", &ms.to_string())
}

/// A remote finctl's configuration: a client of `endpoint_text`, with `user`/`password` when
/// given; a `tls/` endpoint needs the CA that signed the bridge's certificate, and takes a
/// client certificate and key for a bridge that asks for one (mutual TLS).
pub fn client_config(
    endpoint_text: &str,
    credentials: Option<(&str, &str)>,
    tls: &TlsFiles,
) -> Result<Config, RemoteError> {
    let e = endpoint("--remote", endpoint_text)?;
    let mut c = Config::default();
    insert(&mut c, "mode", "\"client\"")?;
    endpoints(&mut c, "connect/endpoints", std::slice::from_ref(&e))?;
    insert(&mut c, "scouting/multicast/enabled", "false")?;
    let pair = cert_and_key(tls, ("--cert", "--key"))?;
    if !e.tls {
        if tls.ca.is_some() || pair.is_some() {
            return Err(cred(format!(
                "--ca, --cert and --key are for a tls/ endpoint, not {}",
                e.text
            )));
        }
    } else {
        let Some(ca) = &tls.ca else {
            return Err(cred(format!(
                "--remote {}: needs --ca FILE, the CA that signed the bridge's certificate",
                e.text
            )));
        };
        let t = "transport/link/tls";
        insert_str(
            &mut c,
            &format!("{t}/root_ca_certificate"),
            &file("--ca", ca)?,
        )?;
        if let Some((cert, key)) = pair {
            insert_str(
                &mut c,
                &format!("{t}/connect_certificate"),
                &file("--cert", cert)?,
            )?;
            insert_str(
                &mut c,
                &format!("{t}/connect_private_key"),
                &file("--key", key)?,
            )?;
            insert(&mut c, &format!("{t}/enable_mtls"), "true")?;
        }
    }
    if let Some((user, password)) = credentials {
        insert(
            &mut c,
            "transport/auth/usrpwd",
            &serde_json::json!({ "user": user, "password": password }).to_string(),
        )?;
    }
    Ok(c)
}

/// What a bridge is, besides its vehicle: where it listens and links, who may use it.
#[derive(Debug, Clone, Default)]
pub struct BridgeLinks<'a> {
    /// zenoh endpoints to listen on.
    pub listen: &'a [String],
    /// Other routers to link to.
    pub connect: &'a [String],
    /// zenoh's user/password dictionary and the users of it who may command.
    pub users: Option<(&'a Path, &'a [String])>,
    /// The TLS files: the bridge's certificate and key, and the CA of its peers.
    pub tls: TlsFiles,
    /// The user and password this bridge presents to the routers it links to.
    pub link_credentials: Option<(&'a str, &'a str)>,
    /// The linked routers that relay other vehicles' keys: user names or certificate common
    /// names.
    pub fleet: &'a [String],
}

/// Beyond loopback, and on any link to another router: TLS, and users who authenticate.
fn check_exposure(
    listen: &[Endpoint],
    connect: &[Endpoint],
    users: bool,
) -> Result<(), RemoteError> {
    for e in listen.iter().filter(|e| !e.loopback) {
        if !e.tls {
            return Err(cred(format!(
                "--listen {}: beyond loopback the bridge listens only with TLS \
                 (--listen tls/HOST:PORT --tls-cert FILE --tls-key FILE) and --users FILE",
                e.text
            )));
        }
        if !users {
            return Err(cred(format!(
                "--listen {}: beyond loopback every client must authenticate: --users FILE",
                e.text
            )));
        }
    }
    for e in connect {
        if !e.tls || !users {
            return Err(cred(format!(
                "--connect {}: a link to another router needs TLS (tls/HOST:PORT with \
                 --tls-ca FILE) and --users FILE",
                e.text
            )));
        }
    }
    Ok(())
}

/// The bridge's configuration: a router on `links.listen`, linked to the routers in
/// `links.connect`; with users, zenoh's user/password dictionary is required of every client
/// and only the operators may reach `finforce/V/command` (`acl`).
pub fn bridge_config(vehicle: &str, links: &BridgeLinks<'_>) -> Result<Config, RemoteError> {
    let mut c = Config::default();
    insert(&mut c, "mode", "\"router\"")?;
    let l: Vec<Endpoint> = links
        .listen
        .iter()
        .map(|e| endpoint("--listen", e))
        .collect::<Result<_, _>>()?;
    let k: Vec<Endpoint> = links
        .connect
        .iter()
        .map(|e| endpoint("--connect", e))
        .collect::<Result<_, _>>()?;
    check_exposure(&l, &k, links.users.is_some())?;
    endpoints(&mut c, "listen/endpoints", &l)?;
    endpoints(&mut c, "connect/endpoints", &k)?;
    insert(&mut c, "scouting/multicast/enabled", "false")?;
    bridge_tls(&mut c, &links.tls, &l, &k)?;
    let operators: &[String] = match links.users {
        Some((users, operators)) => {
            let names = read_users(users)?;
            if let Some(o) = operators.iter().find(|o| !names.contains(o)) {
                return Err(cred(format!(
                    "--operators {o}: not a user of {}",
                    users.display()
                )));
            }
            insert_str(
                &mut c,
                "transport/auth/usrpwd/dictionary_file",
                &users.display().to_string(),
            )?;
            operators
        }
        None => &[],
    };
    if let Some((user, password)) = links.link_credentials {
        if k.is_empty() {
            return Err(cred("--user is for a bridge's --connect links".into()));
        }
        insert_str(&mut c, "transport/auth/usrpwd/user", user)?;
        insert_str(&mut c, "transport/auth/usrpwd/password", password)?;
    }
    // always on: without users every remote session is a viewer
    insert(
        &mut c,
        "access_control",
        &acl::access_control(vehicle, operators, links.fleet).to_string(),
    )?;
    Ok(c)
}

/// The bridge's TLS: its certificate on `tls/` listeners, mutual TLS with `--tls-ca`, and the
/// CA (and its certificate, for mutual TLS) on `tls/` links to other routers.
fn bridge_tls(
    c: &mut Config,
    tls: &TlsFiles,
    listen: &[Endpoint],
    connect: &[Endpoint],
) -> Result<(), RemoteError> {
    let t = "transport/link/tls";
    let pair = cert_and_key(tls, ("--tls-cert", "--tls-key"))?;
    let tls_listen = listen.iter().any(|e| e.tls);
    let tls_connect = connect.iter().any(|e| e.tls);
    if !tls_listen && !tls_connect {
        if tls.ca.is_some() || pair.is_some() {
            return Err(cred(
                "--tls-cert, --tls-key and --tls-ca are for tls/ endpoints".into(),
            ));
        }
        return Ok(());
    }
    if let Some(ca) = &tls.ca {
        insert_str(
            c,
            &format!("{t}/root_ca_certificate"),
            &file("--tls-ca", ca)?,
        )?;
    } else if tls_connect {
        return Err(cred(
            "--connect tls/...: needs --tls-ca FILE, the CA that signed the other router's \
             certificate"
                .into(),
        ));
    }
    match pair {
        Some((cert, key)) => {
            let (cert, key) = (file("--tls-cert", cert)?, file("--tls-key", key)?);
            insert_str(c, &format!("{t}/listen_certificate"), &cert)?;
            insert_str(c, &format!("{t}/listen_private_key"), &key)?;
            insert_str(c, &format!("{t}/connect_certificate"), &cert)?;
            insert_str(c, &format!("{t}/connect_private_key"), &key)?;
        }
        None if tls_listen => {
            return Err(cred(
                "--listen tls/...: needs --tls-cert FILE and --tls-key FILE (the bridge's \
                 certificate and key, PEM)"
                    .into(),
            ))
        }
        None => {}
    }
    // a CA on a listener: every client shows a certificate it signed
    insert(
        c,
        &format!("{t}/enable_mtls"),
        if tls_listen && tls.ca.is_some() {
            "true"
        } else {
            "false"
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn e(text: &str) -> Endpoint {
        endpoint("--listen", text).unwrap()
    }

    #[test]
    fn endpoints_are_checked_and_loopback_is_told() {
        for (text, tls, loopback) in [
            ("tcp/127.0.0.1:7447", false, true),
            ("tls/127.0.0.2:7447", true, true),
            ("tcp/localhost:1", false, true),
            ("tls/[::1]:7447", true, true),
            ("tcp/0.0.0.0:7447", false, false),
            ("tls/10.0.0.5:7447", true, false),
            ("tcp/vehicle.local:7447", false, false),
        ] {
            let got = e(text);
            assert_eq!((got.tls, got.loopback), (tls, loopback), "{text}");
        }
        for bad in [
            "127.0.0.1:7447",
            "udp/1.2.3.4:5",
            "tcp/:5",
            "tls/host:99999",
        ] {
            let err = endpoint("--remote", bad).unwrap_err().to_string();
            assert!(err.contains("--remote") && err.contains(bad), "{err}");
        }
    }

    #[test]
    fn beyond_loopback_only_tls_with_users() {
        let ok = |l: &[&str], k: &[&str], users| {
            let l: Vec<Endpoint> = l.iter().map(|t| e(t)).collect();
            let k: Vec<Endpoint> = k.iter().map(|t| e(t)).collect();
            check_exposure(&l, &k, users)
        };
        assert!(ok(&["tcp/127.0.0.1:7447"], &[], false).is_ok());
        assert!(ok(&["tls/0.0.0.0:7447"], &[], true).is_ok());
        assert!(ok(&["tcp/127.0.0.1:1"], &["tls/10.0.0.1:7447"], true).is_ok());
        for (l, k, users, says) in [
            (&["tcp/0.0.0.0:7447"][..], &[][..], true, "only with TLS"),
            (&["tls/0.0.0.0:7447"][..], &[][..], false, "--users FILE"),
            (
                &["tcp/127.0.0.1:1"][..],
                &["tcp/127.0.0.1:2"][..],
                true,
                "needs TLS",
            ),
            (
                &["tcp/127.0.0.1:1"][..],
                &["tls/10.0.0.1:2"][..],
                false,
                "--users",
            ),
        ] {
            let err = ok(l, k, users).unwrap_err().to_string();
            assert!(err.contains(says), "{l:?} {k:?} {users}: {err}");
        }
    }

    #[test]
    fn tls_files_come_in_pairs_and_only_for_tls() {
        let none = TlsFiles::default();
        assert!(client_config("tcp/127.0.0.1:7447", None, &none).is_ok());
        let err = client_config("tls/127.0.0.1:7447", None, &none)
            .unwrap_err()
            .to_string();
        assert!(err.contains("needs --ca"), "{err}");
        let ca = TlsFiles {
            ca: Some("/nonexistent/ca.pem".into()),
            ..TlsFiles::default()
        };
        let err = client_config("tcp/127.0.0.1:7447", None, &ca)
            .unwrap_err()
            .to_string();
        assert!(err.contains("for a tls/ endpoint"), "{err}");
        let err = client_config("tls/127.0.0.1:7447", None, &ca)
            .unwrap_err()
            .to_string();
        assert!(err.contains("--ca /nonexistent/ca.pem"), "{err}");
        let half = TlsFiles {
            cert: Some("c.pem".into()),
            ..ca
        };
        let err = client_config("tls/127.0.0.1:7447", None, &half)
            .unwrap_err()
            .to_string();
        assert!(err.contains("--cert needs --key"), "{err}");
        let links = BridgeLinks {
            listen: &["tls/127.0.0.1:7447".to_string()],
            ..BridgeLinks::default()
        };
        let err = bridge_config("tuna", &links).unwrap_err().to_string();
        assert!(err.contains("needs --tls-cert"), "{err}");
    }
}
