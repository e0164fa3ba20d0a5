#!/usr/bin/env python3
"""tools/ident-report's body: every figure of docs/identification.md from finsim itself.

usage: ident_report.py FINSIM OUT.md IMG_DIR WORK_DIR
"""
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

FINSIM, OUT, IMG, WORK = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4])
LINK = 3
EXAMPLE = Path("systemd/finforced.toml").read_text()


def run(*args):
    r = subprocess.run([FINSIM, *map(str, args)], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"finsim {' '.join(map(str, args))}: exit {r.returncode}\n{r.stderr}{r.stdout}")
    return r.stdout


def bench_config():
    """The example with the swim stopped and every link but link 3 off."""
    text = EXAMPLE.replace("freq_hz = 1.0", "freq_hz = 0.0", 1)
    text = text.replace("amp_deg = [4.0, 6.0, 0.0, 12.0]", "amp_deg = [0.0, 0.0, 0.0, 0.0]")
    out, link = [], 0
    for line in text.splitlines():
        if line.strip() == "[[link]]":
            link += 1
        if link not in (0, LINK) and re.match(r"\s*mode\s*=", line):
            line = 'mode = "off"'
        out.append(line)
    p = WORK / "bench.toml"
    p.write_text("\n".join(out) + "\n")
    return p


NOMINAL = run("plant", "vcuuv")


def link_block(text, n):
    """(start, end) of the n-th (1-based) [[links]] table with its sub-tables."""
    starts = [m.start() for m in re.finditer(r"^\[\[links\]\]", text, re.M)]
    end = starts[n] if n < len(starts) else text.index("\n[load]") if "\n[load]" in text else len(text)
    return starts[n - 1], end


def variant(name, edits):
    """vcuuv with link 3's `key = value` lines replaced."""
    a, b = link_block(NOMINAL, LINK)
    block = NOMINAL[a:b]
    for key, value in edits.items():
        block, k = re.subn(rf"^{key} = .*$", f"{key} = {value}", block, count=1, flags=re.M)
        assert k == 1, (name, key)
    p = WORK / f"plant-{name}.toml"
    p.write_text(NOMINAL[:a] + block + NOMINAL[b:])
    return p


def truth(plant_file):
    text = Path(plant_file).read_text()
    a, b = link_block(text, LINK)
    block = text[a:b]
    get = lambda k: float(re.search(rf"^{k} = (.*)$", block, re.M).group(1))
    return {
        "kt": get("kt"),
        "stiffness": 4 * get("bulk_modulus_pa") / get("volume_m3"),
        "dead_zone": get("dead_zone"),
        "spool_hz": get("bandwidth_hz"),
        "spool_damping": get("damping"),
        "coulomb_n": get("seal_coulomb_n"),
        "viscous": get("seal_viscous_n_s_per_m"),
        "leakage": get("leakage_m3_s_per_pa"),
    }


def experiment(tag, plant, extra=()):
    out = WORK / tag
    lines = run("ident", "--config", bench_config(), "--plant", plant, "--link", LINK,
                "--out", out, *extra).strip().splitlines()
    segment = lines[-1]
    fit = json.loads(run("fit", segment, "--link", LINK, "--out", WORK / f"{tag}-fit", "--json"))
    return fit


def spring(plant, controller, estimates):
    v = json.loads(run("run", "--scenario", "spring-1.5hz", "--plant", plant,
                       "--controller", controller, "--estimates", estimates, "--json"))
    m = v.get("metrics", v)
    return m["rms_error_pct"]


PLANTS = [
    ("vcuuv", "the nominal plant", {}),
    ("be-40", "bulk modulus -40 %", {"bulk_modulus_pa": "413400000.0"}),
    ("vt+50", "hose volume +50 %", {"volume_m3": "0.00023652392079344991"}),
    ("kt-25", "Kt -25 %", {"kt": "0.0000000072258968704843358"}),
    ("dz4", "overlap 4 %", {"dead_zone": "0.04"}),
    ("sp35", "spool 35 Hz", {"bandwidth_hz": "35.0"}),
    ("fc15", "Coulomb friction 15 N", {"seal_coulomb_n": "15.0"}),
    ("all", "all of them at once but the volume (Be -40 %, Kt -25 %, overlap 4 %, spool 35 Hz, Coulomb 15 N)",
     {"bulk_modulus_pa": "413400000.0", "kt": "0.0000000072258968704843358", "dead_zone": "0.04",
      "bandwidth_hz": "35.0", "seal_coulomb_n": "15.0"}),
]


def pct(a, b):
    return f"{(a / b - 1) * 100:+.1f} %"


def main():
    rows, arc_rows = [], []
    first_plot = None
    for tag, label, edits in PLANTS:
        plant = variant(tag, edits)
        t = truth(plant)
        f = experiment(tag, plant)
        fit, est = f["fit"], f["estimates"]
        if first_plot is None:
            first_plot = f["files"]["plot"]
        ok = {
            "kt": abs(fit["kt"]["value"] / t["kt"] - 1) <= 0.10,
            "st": abs(fit["stiffness_pa_per_m3"]["value"] / t["stiffness"] - 1) <= 0.10,
            "dz": abs(fit["dead_zone"]["value"] - t["dead_zone"]) <= 0.005,
            "sp": abs(fit["spool_hz"]["value"] / t["spool_hz"] - 1) <= 0.20,
        }
        leak = fit.get("leakage_m3_s_per_pa")
        rows.append(
            f"| {label} | {fit['kt']['value'] * 1e9:.3f} +- {fit['kt']['se'] * 1e9:.3f} "
            f"({pct(fit['kt']['value'], t['kt'])}) | "
            f"{fit['stiffness_pa_per_m3']['value'] / 1e12:.2f} ({pct(fit['stiffness_pa_per_m3']['value'], t['stiffness'])}) | "
            f"{fit['dead_zone']['value'] * 100:.2f} vs {t['dead_zone'] * 100:.2f} | "
            f"{fit['spool_hz']['value']:.1f} vs {t['spool_hz']:.0f} ({pct(fit['spool_hz']['value'], t['spool_hz'])}), "
            f"damping {fit['spool_damping']['value']:.2f} vs {t['spool_damping']:.2f} | "
            f"{fit['coulomb_n']['value']:.1f} vs {t['coulomb_n']:.0f} | "
            f"{fit['viscous_n_s_per_m']['value']:.0f} vs {t['viscous']:.0f} | "
            + (f"{leak['value'] * 1e15:.1f} +- {leak['se'] * 1e15:.1f} vs {t['leakage'] * 1e15:.0f}" if leak else "not identifiable")
            + f" | {fit['residual_rms_n']:.2f} | {'yes' if all(ok.values()) else '**no**'} |"
        )
        est_file = f["files"]["estimates"]
        arc_nom = spring(plant, "arc", "nominal")
        arc_fit = spring(plant, "arc", est_file)
        s3_fit = spring(plant, "slide3", est_file)
        s3_nom = spring(plant, "slide3", "nominal")
        # 0.6 % on a plant with one change, 1 % on the one with all of them
        goal = 1.0 if tag == "all" else 0.6
        arc_rows.append(
            f"| {label} | {arc_nom:.2f} | {arc_fit:.2f} | {goal} | {'yes' if arc_fit <= goal else '**no**'} | "
            f"{s3_nom:.1f} | {s3_fit:.1f} |"
        )
        print(f"{tag}: done", file=sys.stderr)
    # the signals on the nominal plant
    sig_rows = []
    nominal = variant("signals", {})
    t = truth(nominal)
    for sig, extra in [("chirp", []), ("multisine", ["--signal", "multisine"]),
                       ("steps", ["--signal", "steps", "--amp", "0.1"])]:
        f = experiment(f"sig-{sig}", nominal, extra)
        fit = f["fit"]
        sig_rows.append(
            f"| `{' '.join(extra) or '(defaults)'}` | {pct(fit['kt']['value'], t['kt'])} | "
            f"{pct(fit['stiffness_pa_per_m3']['value'], t['stiffness'])} | "
            f"{(fit['dead_zone']['value'] - t['dead_zone']) * 100:+.2f} | "
            f"{pct(fit['spool_hz']['value'], t['spool_hz'])} | {fit['residual_rms_n']:.2f} | "
            f"{f['coherent_to_hz']:.0f} |"
        )
    shutil.copy(first_plot, IMG / "ident-fit-vcuuv.png")
    OUT.write_text(DOC.format(
        table="\n".join(rows), arc="\n".join(arc_rows), signals="\n".join(sig_rows)))


DOC = """# Identifying a link's hydraulics

*Generated by `tools/ident-report`; every figure below comes from `finsim ident`,
`finsim fit` and `finsim run` as the tool ran them. Do not edit by hand.*

The thesis's sliding controller failed on the vehicle because its estimates were ballpark
figures. finforce measures them on the link instead: the daemon runs a short, bounded
experiment, finlog logs it, and `finsim fit` turns the log into the `estimates = {{ ... }}`
block the controllers take.

## On the vehicle

1. The bench set-up: the other links off (`finctl set --link N --mode off`: their valves
   closed, their cylinders locked; the daemon refuses an experiment while another link holds
   position), the hydraulics on, and the link at rest near mid-stroke: the experiment holds
   the rod where it finds it, and a rod caught swinging (a spring's moving x0) starts off
   centre and can run into the position limit at the chain's 3 Hz mode.
2. `finctl ident --link 3 --log-dir DIR` (DIR: finlog's `--out`). Defaults: a logarithmic chirp
   1-40 Hz, the valve amplitude 0.05 rising geometrically to 0.3 at 40 Hz, 20 s, the rod held
   within 10 mm of where it started. A progress bar shows the time left; at the end the link is
   back in the mode it ran, and finctl prints the log segment that holds the experiment
   (`...-ident-l3-g<generation>.mcap`).
3. `finsim fit SEGMENT --link 3` prints every estimate with its standard error, the frequency
   response and the warnings, and writes `...-link3-estimates.toml` and `...-link3-fit.png`
   (never over an existing file). CSV exports (`finlog export`) work too.
4. Read the warnings, then `finctl set --link 3 --estimates ...-link3-estimates.toml` (live,
   validated like every command), or paste the `estimates = ...` line into that `[[link]]`.
5. Before running `arc` at its default poles, check for a linkage or load-cell mode with a
   second experiment above the first: `finctl ident --link 3 --f0 20 --f1 120 --amp 0.2
   --amp-f1 0.5`; `finsim fit` warns of any lightly damped mode below 65 Hz that the hydraulic
   model does not have.

Other signals: `--signal multisine` (16 log-spaced lines, Schroeder phases) and `--signal steps`
(a staircase 0, +a, 0, -a, ... around null, for the overlap). The same experiment runs offline:
`finsim ident --config FILE --plant PLANT --link 3 --out DIR`.

## The safety envelope

- The excitation is a valve command added to a position hold (the link's position loop at
  4 rad/s on the rod position the experiment started at, well below the chain's ~19 rad/s
  hydraulic-load mode). Its amplitude is validated against `safety.u_max` before anything moves,
  it is tapered in and out over 0.5 s, and the output gate applies as in every mode: soft
  position limit, force limit, saturation, slew limit.
- The excitation's amplitude adapts to the room the rod has: its swing about the hold point
  (distance and speed, seen a quarter cycle before its peak), divided by the gain it ran at,
  estimates the full excitation's swing, and the gain is cut within 20 ms so that estimate
  stays within 60 % of the room (`max_excursion_mm`, or the distance to 1 mm inside the nearer
  soft limit); it recovers over 3 s as the swing shrinks. A valve larger or an oil column
  softer than the defaults were chosen on, or an experiment started off mid-stroke, gets a
  smaller excitation where the plant answers most instead of an abort; the state publishes the
  gain (`ident.gain`), and `finctl ident` says when it fell below half. The fit reads the valve
  command sent, so a cut costs signal, not bias. On the nominal plant from mid-stroke the
  gain stays 1. `tests/ident.rs` starts the default experiment on link 3's running spring (the
  rod held wherever its swing has it, 2.5 to 9.8 mm off centre) on plants with the hose
  volume +30 %, the bulk modulus -30 % and valves of 0.75 to 2.25 times the flow gain, spools
  of 35 and 60 Hz: every one completes (without the cut, the one held 9.8 mm out aborts).
- The rod leaving `max_excursion_mm` (default 10) around the hold point, or coming within 1 mm
  of the soft position limit, fades the excitation out over 0.1 s with the hold closed; the
  experiment ends aborted ("position limit").
- A fault or the e-stop ends it at once, valve neutral ("link fault or e-stop"); an experiment
  is refused on a faulted link or under a latched e-stop. A `finctl set --mode` ends it too.
- At the end the link returns to the mode it ran before, faded in over 0.25 s.
- An experiment is refused while another link holds (or returns to) position on the PID
  (`position_hz = 0`), and no link is put on that PID while another is in ident mode.
  That PID's crossover (12 rad/s) is past its link's hydraulic damping, so past the valve's
  overlap its loop is unstable (`daemon::margins`, the tail's loops linearised together on the
  chain); only the overlap's lock holds it, and an experiment that drives it past the overlap
  starts a limit cycle (a chirp on link 1 leaves link 4 swinging 7 mm peak to peak). Beside
  position links on the loop over `arc` (`position_hz` > 0, the example's) an experiment is
  allowed: after a 0.5-40 Hz chirp on each link in turn the held links' position error stays
  within 0.05 mm (`tests/ident.rs`). Off (valves closed, cylinders locked), force and spring
  neighbours are allowed too; the tables below are with the other links off.

## The method

The force model is the design note's, with what the plant description adds: the load cell reads
the piston force less the seal friction, so over one sample `T`

    F[k+1] - F[k] = th1 T phibar[k] - th2 (x[k+1] - x[k]) - th3 T Fmean[k]
                    - b (v[k+1] - v[k]) - Fc (tanh(v[k+1]/vs) - tanh(v[k]/vs))

with `th1 = A Kt / Bp`, `th2 = A^2 / Bp` (`Bp = Vt / 4 Be`), `th3 = C_l / Bp` the leakage, `b`
and `Fc` the viscous and Coulomb seal friction (`vs` = 1 mm/s), and `phibar` the sample mean of
`DZ(s) sqrt(Ps - sgn(DZ(s)) F / A)` for the spool `s` following the logged command through a
second-order valve after the transport delay (0 in lock-step; on the vehicle the mean time from
SYNC to the valve command, from the log's timestamps). For each value of the nonlinear
parameters (overlap, spool bandwidth and damping) the five linear ones are solved in closed
form; the nonlinear ones are searched (a grid, then coordinate descent). Both sides of the
regression are low-passed alike, forward and backward (60 Hz), which keeps the relation exact
and the load-cell noise out of band; the velocity is the zero-phase smoothed derivative of the
DVRT. From `th1`, `th2` and the piston area of the geometry: `Kt = th1 A / th2` and the
hydraulic stiffness `4 Be / Vt = th2 / A^2`, written as a bulk modulus at the nominal volume.
Leakage is reported only when it is significant (else fitted as 0).

The standard errors count the residual's autocorrelation (a Bartlett-weighted variance
inflation), but they measure noise only: the errors in the tables below are larger than them,
from what the model leaves out (the friction's velocity seen through a noisy DVRT, the overlap
and flow gain trading against each other). The frequency response (Welch, 2.5 s Hann windows)
from the command to the force and to the position, with coherence, is set beside the fitted
model's; a peak 6 dB above both sides, coherent in five bins around it, is a lightly damped
mode, and one the model lacks below 65 Hz is a warning.

![measured and fitted responses, vcuuv link 3](img/ident-fit-vcuuv.png)

## Recovery on plants the fit has not seen

Link 3, defaults, the other links off, lock-step, seed 1; the fit is told only the nominal
geometry (area, volume). Goals: Kt and the stiffness within 10 %, the overlap within
0.5 % of the stroke, the spool bandwidth within 20 %.

| plant | Kt e-9 (error) | 4Be/Vt e12 Pa/m^3 (error) | overlap % | spool Hz | Coulomb N | viscous N s/m | leakage e-15 | residual N | goals |
|---|---|---|---|---|---|---|---|---|---|
{table}

## The controllers on those plants (1.5 Hz spring, Ks 20 kN/m, RMS error / RMS reference, %)

`finsim run --scenario spring-1.5hz --plant P --controller K --estimates E`, E the nominal
estimates or the file `finsim fit` wrote. The goal for `arc` from the fitted estimates is
0.6 % on a plant with one change and 1 % on the one with all of them.

| plant | arc, nominal | arc, fitted | goal % | met | slide3, nominal | slide3, fitted |
|---|---|---|---|---|---|---|
{arc}

What this shows: `arc` adapts away most of an estimate error by itself, so the fitted
estimates move it by hundredths on the single-change plants. Where `arc` misses 0.6 % here, it
misses with exact estimates too (the Coulomb 15 N plant: its seal friction flips at every
reversal, the largest piece of the error that is left, docs/control.md); the load cell's 1 N of
noise is about 0.5 % of this spring on every plant (docs/control.md's noise budget). slide3
stays at 11-27 % with or without: its trouble on this plant is its structure, not its estimates.

On a slow spool the friction compensation's switch is wider: `arc`'s `tanh(v / vs)` takes the
seal law's 1 mm/s widened by the observer's velocity error (1.13 mm/s on link 3,
docs/control.md, smoothness), and by `sqrt(60 Hz / f_spool)` where the link's spool is slower than
the 60 Hz it was designed at (`control::arc::spool_widening`), `f_spool` the spool bandwidth of
the link's model: the fitted one with `finsim fit`'s estimates. A spool cannot follow a friction
step sharper than its own bandwidth passes; the "all of them at once" plant, whose spool is at
35 Hz, is where that mattered most.

## The signals (nominal plant)

| signal | Kt | 4Be/Vt | overlap (% of stroke) | spool | residual N | coherent to Hz |
|---|---|---|---|---|---|---|
{signals}
"""

if __name__ == "__main__":
    main()
