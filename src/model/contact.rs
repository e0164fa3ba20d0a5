//! What the tail can touch: obstacles in the way of a link and external force pulses, the
//! plant's truth about contact (never sent to the daemon; the emulator logs it beside the
//! frames).
//!
//! - An **obstacle** is a frictionless point fixed in the water: a diver's hand or chest, or a
//!   wall. It sits where link `n`'s point at `lever_m` from its pivot is when that joint is at
//!   `angle_deg` and every joint before it is straight, and it blocks that point's motion
//!   beyond it, on the side the sign of `angle_deg` names. Penetrated by `delta` along its
//!   normal at speed `delta'`, it pushes back with `k delta + c delta'` (never pulls). On the
//!   chain its force reaches every joint up to `n` through the point's Jacobian
//!   (`tau = J^T f`), so the links before it feel it too; on an independent load it acts on
//!   link `n`'s joint alone.
//! - A **pulse** is a force along link `n`'s rod, N (positive extends), on the load alone: what
//!   a hand on the rod would do, and the detection goal's "force step at the rod".
//!
//! Each is present from `start_s` for `duration_s`. An obstacle placed where the tail already
//! is cannot be inside it: it takes hold only once its point is clear of it (a hand put in
//! the fin's way meets the fin when the fin comes back). The plant adds their forces as
//! piston-equivalent forces (`tau_j / d_j`) beside the rods'. Pure, no allocation in
//! [`Contacts::forces`].

use nalgebra::{Vector2, Vector4};
use serde::{Deserialize, Serialize};

use super::N_LINKS;
use crate::validate::{in_range, non_negative, positive, InvalidParam};

/// One thing in the tail's way.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Contact {
    /// A point obstacle in the way of one link.
    Obstacle {
        /// Link 1-4.
        link: usize,
        /// The joint angle at which the link's point meets it, deg (its sign: the side).
        angle_deg: f64,
        /// Where on the link it touches, m from the link's pivot.
        lever_m: f64,
        /// Contact stiffness at that point, N/mm.
        stiffness_n_per_mm: f64,
        /// Contact damping at that point, N s/m.
        damping_n_s_per_m: f64,
        /// Present from, s.
        start_s: f64,
        /// For, s (`inf`: to the end).
        duration_s: f64,
    },
    /// A force along one link's rod.
    Pulse {
        /// Link 1-4.
        link: usize,
        /// The force, N (positive extends the rod).
        force_n: f64,
        /// From, s.
        start_s: f64,
        /// For, s.
        duration_s: f64,
    },
}

/// The geometry the obstacles need: per link its length, `Ka` and crank.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactGeometry {
    /// Pivot-to-pivot lengths, m (on an independent load only link `n`'s lever counts).
    pub length_m: [f64; N_LINKS],
    /// Joint angle per piston travel, rad/m.
    pub ka_rad_per_m: [f64; N_LINKS],
    /// Crank arms, m.
    pub crank_m: [f64; N_LINKS],
    /// Whether the links form a chain (the obstacle's force reaches the joints before it).
    pub chain: bool,
}

/// The contacts of one run, validated.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Contacts(pub Vec<Contact>);

impl Contact {
    /// The link it acts on, 0-based.
    pub fn link(&self) -> usize {
        match *self {
            Self::Obstacle { link, .. } | Self::Pulse { link, .. } => link.saturating_sub(1),
        }
    }

    /// Whether it is present at time `t`.
    pub fn present(&self, t: f64) -> bool {
        let (start, dur) = match *self {
            Self::Obstacle {
                start_s,
                duration_s,
                ..
            }
            | Self::Pulse {
                start_s,
                duration_s,
                ..
            } => (start_s, duration_s),
        };
        t >= start && t < start + dur
    }

    /// Check every field; the error names it.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        let (link, start, dur) = match *self {
            Self::Obstacle {
                link,
                angle_deg,
                lever_m,
                stiffness_n_per_mm,
                damping_n_s_per_m,
                start_s,
                duration_s,
            } => {
                if !(angle_deg.is_finite() && angle_deg != 0.0 && angle_deg.abs() <= 60.0) {
                    return Err(InvalidParam::new(
                        "angle_deg",
                        angle_deg,
                        "within +-60 deg and not 0 (its sign says the side)",
                    ));
                }
                positive("lever_m", lever_m, 2.0)?;
                positive("stiffness_n_per_mm", stiffness_n_per_mm, 1.0e6)?;
                non_negative("damping_n_s_per_m", damping_n_s_per_m, 1.0e6)?;
                (link, start_s, duration_s)
            }
            Self::Pulse {
                link,
                force_n,
                start_s,
                duration_s,
            } => {
                in_range("force_n", force_n, -1.0e4, 1.0e4)?;
                (link, start_s, duration_s)
            }
        };
        if !(1..=N_LINKS).contains(&link) {
            return Err(InvalidParam::new("link", link, "1 to 4"));
        }
        in_range("start_s", start, 0.0, 1.0e7)?;
        if dur.is_nan() || dur <= 0.0 {
            return Err(InvalidParam::new(
                "duration_s",
                dur,
                "positive (inf: to the end)",
            ));
        }
        Ok(())
    }
}

impl Contacts {
    /// The most contacts a run takes.
    pub const MAX: usize = 64;

    /// Check each; the error names it (`contacts[1].lever_m`).
    pub fn validate(&self) -> Result<(), InvalidParam> {
        if self.0.len() > Self::MAX {
            return Err(InvalidParam::new(
                "contacts",
                self.0.len(),
                format!("at most {} contacts", Self::MAX),
            ));
        }
        for (i, c) in self.0.iter().enumerate() {
            c.validate()
                .map_err(|e| e.within(&format!("contacts[{i}]")))?;
        }
        Ok(())
    }

    /// None.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Which obstacles hold at `t` (bit `i` for contact `i`), from those that held before
    /// (`engaged`): one present takes hold once its point is clear of it; one gone lets go.
    /// Pulses always hold while present.
    #[inline]
    pub fn engage(&self, g: &ContactGeometry, t: f64, theta: &Vector4<f64>, engaged: u64) -> u64 {
        let mut out = 0u64;
        for (i, c) in self.0.iter().enumerate().take(Self::MAX) {
            let holds = c.present(t)
                && (holds(engaged, i)
                    || matches!(c, Contact::Pulse { .. })
                    || depth(c, g, theta).0 <= 0.0);
            out |= u64::from(holds) << i;
        }
        out
    }

    /// The piston-equivalent forces of every contact that holds (`engaged`, from
    /// [`Self::engage`]) and is present at `t`, with the joints at `theta` turning at `omega`,
    /// N (added to the rods' forces on the load).
    #[inline]
    pub fn forces(
        &self,
        g: &ContactGeometry,
        t: f64,
        (theta, omega): (&Vector4<f64>, &Vector4<f64>),
        engaged: u64,
    ) -> Vector4<f64> {
        let mut f = Vector4::zeros();
        for (_, c) in self
            .0
            .iter()
            .enumerate()
            .filter(|(i, c)| holds(engaged, *i) && c.present(t))
        {
            let n = c.link();
            match *c {
                Contact::Pulse { force_n, .. } => f[n] += force_n,
                Contact::Obstacle { .. } => {
                    let (mag, jn) = obstacle(c, g, theta, omega);
                    for (i, j) in jn.iter().enumerate() {
                        // tau_i = f . J_i, with f = -mag * normal
                        f[i] -= mag * j / g.crank_m[i];
                    }
                }
            }
        }
        f
    }

    /// The normal force each contact puts on the tail now, N (a pulse: its force while it
    /// lasts, else 0): the truth a log keeps.
    pub fn truth(
        &self,
        g: &ContactGeometry,
        t: f64,
        (theta, omega): (&Vector4<f64>, &Vector4<f64>),
        engaged: u64,
    ) -> impl Iterator<Item = f64> + '_ {
        let (g, theta, omega) = (*g, *theta, *omega);
        self.0.iter().enumerate().map(move |(i, c)| match *c {
            _ if !c.present(t) => 0.0,
            Contact::Pulse { force_n, .. } => force_n,
            _ if !holds(engaged, i) => 0.0,
            Contact::Obstacle { .. } => obstacle(c, &g, &theta, &omega).0,
        })
    }
}

/// Whether contact `i` holds in the mask `engaged` ([`Contacts::engage`]).
#[inline]
fn holds(engaged: u64, i: usize) -> bool {
    i < Contacts::MAX && engaged & (1 << i) != 0
}

/// An obstacle's normal force (>= 0) and, per joint, its normal's projection on the contact
/// point's Jacobian column (zero after its link, and before it on an independent load).
#[inline]
fn obstacle(
    c: &Contact,
    g: &ContactGeometry,
    theta: &Vector4<f64>,
    omega: &Vector4<f64>,
) -> (f64, [f64; N_LINKS]) {
    let Contact::Obstacle {
        stiffness_n_per_mm,
        damping_n_s_per_m,
        ..
    } = *c
    else {
        return (0.0, [0.0; N_LINKS]);
    };
    let (d, jn) = depth(c, g, theta);
    if d <= 0.0 {
        return (0.0, [0.0; N_LINKS]);
    }
    let rate: f64 = (0..N_LINKS).map(|i| jn[i] * omega[i]).sum();
    let mag = (stiffness_n_per_mm * 1e3 * d + damping_n_s_per_m * rate).max(0.0);
    (mag, jn)
}

/// How far an obstacle's point is past it, m (negative: clear of it), and per joint its
/// normal's projection on the point's Jacobian column.
#[inline]
fn depth(c: &Contact, g: &ContactGeometry, theta: &Vector4<f64>) -> (f64, [f64; N_LINKS]) {
    let Contact::Obstacle {
        angle_deg, lever_m, ..
    } = *c
    else {
        return (f64::NEG_INFINITY, [0.0; N_LINKS]);
    };
    let n = c.link();
    let e = |p: f64| Vector2::new(p.cos(), p.sin());
    let ep = |p: f64| Vector2::new(-p.sin(), p.cos());
    let first = if g.chain { 0 } else { n };
    let ac = angle_deg.to_radians();
    let normal = ep(ac) * ac.signum();
    // where the point meets the obstacle, relative to the first moving pivot
    let upstream: f64 = (first..n).map(|j| g.length_m[j]).sum();
    let meet = Vector2::new(upstream, 0.0) + e(ac) * lever_m;
    let mut phi = 0.0;
    let mut p = Vector2::zeros();
    let mut cols = [Vector2::zeros(); N_LINKS];
    let mut phis = [0.0; N_LINKS];
    for j in first..=n {
        phi += theta[j];
        phis[j] = phi;
        let l = if j == n { lever_m } else { g.length_m[j] };
        p += e(phi) * l;
    }
    // column i: the sum over the links from i to n of their lever's perpendicular
    for i in first..=n {
        let mut col = ep(phis[n]) * lever_m;
        for j in i..n {
            col += ep(phis[j]) * g.length_m[j];
        }
        cols[i] = col;
    }
    let mut jn = [0.0; N_LINKS];
    for i in first..=n {
        jn[i] = cols[i].dot(&normal);
    }
    ((p - meet).dot(&normal), jn)
}

/// The form `--contact` takes, for error messages.
pub const SPEC_FORM: &str =
    "obstacle:link=N,angle=DEG,lever=M,stiffness=N_PER_MM[,damping=N_S_PER_M][,at=S][,for=S] \
     or pulse:link=N,force=N[,at=S][,for=S]";

impl std::str::FromStr for Contact {
    type Err = InvalidParam;

    /// `obstacle:link=4,angle=10,lever=0.39,stiffness=20,damping=50,at=2,for=1` or
    /// `pulse:link=4,force=50,at=3,for=0.5` (`at` 0 and `for` inf unless given); validated.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (kind, rest) = s
            .split_once(':')
            .ok_or_else(|| InvalidParam::new("contact", s, SPEC_FORM))?;
        let mut keys: Vec<(&str, f64)> = Vec::new();
        for kv in rest.split(',').filter(|kv| !kv.trim().is_empty()) {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| InvalidParam::new("contact", kv, "key=value"))?;
            let (k, v) = (k.trim(), v.trim());
            let x: f64 = v.parse().map_err(|_| InvalidParam::new(k, v, "a number"))?;
            if keys.iter().any(|(seen, _)| *seen == k) {
                return Err(InvalidParam::new(k, v, "given once"));
            }
            keys.push((k, x));
        }
        let allowed: &[&str] = match kind.trim() {
            "obstacle" => &[
                "link",
                "angle",
                "lever",
                "stiffness",
                "damping",
                "at",
                "for",
            ],
            "pulse" => &["link", "force", "at", "for"],
            other => return Err(InvalidParam::new("contact", other, "obstacle or pulse")),
        };
        if let Some((k, _)) = keys.iter().find(|(k, _)| !allowed.contains(k)) {
            return Err(InvalidParam::new(
                *k,
                kind,
                format!("one of {}", allowed.join(", ")),
            ));
        }
        let get = |k: &str| keys.iter().find(|(key, _)| *key == k).map(|(_, v)| *v);
        let need = |k: &str| get(k).ok_or_else(|| InvalidParam::new(k, "missing", SPEC_FORM));
        let link_f = need("link")?;
        if link_f.fract() != 0.0 || !(1.0..=4.0).contains(&link_f) {
            return Err(InvalidParam::new("link", link_f, "1 to 4"));
        }
        let link = link_f as usize;
        let start_s = get("at").unwrap_or(0.0);
        let duration_s = get("for").unwrap_or(f64::INFINITY);
        let c = if kind.trim() == "obstacle" {
            Self::Obstacle {
                link,
                angle_deg: need("angle")?,
                lever_m: need("lever")?,
                stiffness_n_per_mm: need("stiffness")?,
                damping_n_s_per_m: get("damping").unwrap_or(0.0),
                start_s,
                duration_s,
            }
        } else {
            Self::Pulse {
                link,
                force_n: need("force")?,
                start_s,
                duration_s,
            }
        };
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_spec_is_read_and_its_errors_name_the_key() {
        let c: Contact = "pulse:link=4,force=50,at=3,for=0.5".parse().unwrap();
        assert_eq!(
            c,
            Contact::Pulse {
                link: 4,
                force_n: 50.0,
                start_s: 3.0,
                duration_s: 0.5
            }
        );
        let o: Contact = "obstacle:link=2,angle=-8,lever=0.2,stiffness=20"
            .parse()
            .unwrap();
        assert!(matches!(o, Contact::Obstacle { duration_s, .. } if duration_s.is_infinite()));
        for (spec, field) in [
            ("pulse:link=5,force=1", "link"),
            ("pulse:link=2.5,force=1", "link"),
            ("pulse:link=2", "force"),
            ("pulse:link=2,force=x", "force"),
            ("pulse:link=2,force=1,force=2", "force"),
            ("pulse:link=2,force=1,angle=3", "angle"),
            ("wall:link=2", "contact"),
            ("link=2", "contact"),
            (
                "obstacle:link=1,angle=0,lever=0.2,stiffness=20",
                "angle_deg",
            ),
            (
                "obstacle:link=1,angle=5,lever=0.2,stiffness=-1",
                "stiffness_n_per_mm",
            ),
            ("pulse:link=1,force=1,for=0", "duration_s"),
        ] {
            let e = spec.parse::<Contact>().unwrap_err();
            assert_eq!(e.field, field, "{spec}: {e}");
        }
    }

    proptest! {
        #[test]
        fn any_spec_is_read_or_refused_without_a_panic(s in "\\PC{0,60}") {
            let _ = s.parse::<Contact>();
        }

        #[test]
        fn a_pulse_round_trips(link in 1usize..=4, f in -1e4f64..1e4, at in 0.0f64..100.0) {
            let c: Contact = format!("pulse:link={link},force={f},at={at},for=1").parse().unwrap();
            prop_assert_eq!(c, Contact::Pulse { link, force_n: f, start_s: at, duration_s: 1.0 });
        }
    }

    fn geometry(chain: bool) -> ContactGeometry {
        ContactGeometry {
            length_m: [0.29, 0.28, 0.26, 0.39],
            ka_rad_per_m: [17.6, 18.9, 33.8, 42.8],
            crank_m: [0.058, 0.054, 0.030, 0.024],
            chain,
        }
    }

    fn wall(link: usize, angle_deg: f64) -> Contact {
        Contact::Obstacle {
            link,
            angle_deg,
            lever_m: 0.3,
            stiffness_n_per_mm: 20.0,
            damping_n_s_per_m: 0.0,
            start_s: 0.0,
            duration_s: f64::INFINITY,
        }
    }

    #[test]
    fn an_obstacle_pushes_back_only_once_the_link_passes_it() {
        let c = Contacts(vec![wall(4, 10.0)]);
        let g = geometry(true);
        let z = Vector4::zeros();
        let before = Vector4::new(0.0, 0.0, 0.0, 9.0_f64.to_radians());
        assert_eq!(c.forces(&g, 1.0, (&before, &z), u64::MAX), Vector4::zeros());
        let past = Vector4::new(0.0, 0.0, 0.0, 11.0_f64.to_radians());
        let f = c.forces(&g, 1.0, (&past, &z), u64::MAX);
        // 1 deg at 0.3 m is 5.2 mm: 105 N at the point, 0.3 m from joint 4
        let mag: f64 = c.truth(&g, 1.0, (&past, &z), u64::MAX).sum();
        assert!(
            (mag - 20.0 * 300.0 * (1.0_f64.to_radians()).sin()).abs() < 1.0,
            "{mag}"
        );
        let lever = 0.3 * 1.0_f64.to_radians().cos();
        assert!((f[3] * g.crank_m[3] + mag * lever).abs() < 1e-9, "{f}");
        // the joints before it carry it on longer levers
        assert!(f[0] < 0.0 && f[1] < 0.0 && f[2] < 0.0);
        assert!(f[2] * g.crank_m[2] < f[3] * g.crank_m[3]);
    }

    #[test]
    fn an_obstacle_placed_inside_the_tail_takes_hold_once_the_tail_is_clear_of_it() {
        let c = Contacts(vec![wall(4, 10.0)]);
        let g = geometry(true);
        let past = Vector4::new(0.0, 0.0, 0.0, 11.0_f64.to_radians());
        let clear = Vector4::new(0.0, 0.0, 0.0, 9.0_f64.to_radians());
        assert_eq!(c.engage(&g, 1.0, &past, 0), 0);
        let held = c.engage(&g, 1.0, &clear, 0);
        assert_eq!(held, 1);
        assert_eq!(
            c.engage(&g, 1.0, &past, held),
            1,
            "it holds on once it held"
        );
    }

    #[test]
    fn the_other_side_and_an_independent_load() {
        let g = geometry(false);
        let c = Contacts(vec![wall(2, -5.0)]);
        let z = Vector4::zeros();
        let past = Vector4::new(0.3, -6.0_f64.to_radians(), 0.0, 0.0);
        let f = c.forces(&g, 0.0, (&past, &z), u64::MAX);
        assert!(f[1] > 0.0, "pushes back up: {f}");
        assert_eq!((f[0], f[2], f[3]), (0.0, 0.0, 0.0));
    }

    #[test]
    fn a_contact_is_there_only_for_its_time() {
        let p = Contact::Pulse {
            link: 3,
            force_n: 50.0,
            start_s: 2.0,
            duration_s: 0.5,
        };
        let c = Contacts(vec![p]);
        let g = geometry(true);
        let z = Vector4::zeros();
        assert_eq!(c.forces(&g, 1.9, (&z, &z), u64::MAX)[2], 0.0);
        assert_eq!(c.forces(&g, 2.0, (&z, &z), u64::MAX)[2], 50.0);
        assert_eq!(c.forces(&g, 2.5, (&z, &z), u64::MAX)[2], 0.0);
    }

    #[test]
    fn bad_contacts_are_named() {
        let mut bad = wall(5, 10.0);
        let c = Contacts(vec![wall(1, 3.0), bad]);
        assert_eq!(c.validate().unwrap_err().field, "contacts[1].link");
        bad = wall(1, 0.0);
        assert_eq!(bad.validate().unwrap_err().field, "angle_deg");
        let p = Contact::Pulse {
            link: 1,
            force_n: 1.0,
            start_s: 0.0,
            duration_s: 0.0,
        };
        assert_eq!(p.validate().unwrap_err().field, "duration_s");
    }
}
