"""Writes docs/thesis-reproduction.md from `finsim run --json` (called by tools/thesis-report)."""
import json
import pathlib
import platform
import subprocess
import sys

FINSIM, OUT, IMG = sys.argv[1:4]
CONTROLLERS = ["linear", "linear-vcuuv", "slide2", "slide3"]


def run(*args, plot=None):
    cmd = [FINSIM, "run", "--json", *args]
    if plot:
        # the report's own image, regenerated (finsim never writes over a file)
        pathlib.Path(IMG, plot).unlink(missing_ok=True)
        cmd += ["--plot", f"{IMG}/{plot}"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def scenarios():
    out = subprocess.run([FINSIM, "scenarios", "--json"], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def row(label, d):
    return (f"| {label} | {d['rms_error_pct']:.2f} | {d['max_error_pct']:.1f} | "
            f"{d['max_abs_error_pa']:.0f} | {d['peak_pressure_pa']:.3g} | {d['u_lo']:.2f} .. {d['u_hi']:.2f} | "
            f"{d['u_max_step']:.3f} | {100 * d['saturation_fraction']:.1f} | {'yes' if d['stable'] else '**no**'} | "
            f"{d['realtime_factor']:.0f} |")


HEAD = ("| run | RMS err % | max err % | max err Pa | peak pu Pa | u range | max du | sat % | stable | RT x |\n"
        "|---|---|---|---|---|---|---|---|---|---|")

THESIS = {
    "thesis-slide2": "0.1 % (fig 4-5), peak pu about -1e6 Pa, u chatters, reaches about -0.8",
    "thesis-slide3": "about 0.5 % (fig 4-8), u smooth, +0.1 .. -0.7",
    "spring-0.25hz": "~10 % with a 4 Hz resonance (fig 3-4)",
    "spring-0.5hz": "~10 % (fig 3-5)",
    "spring-1.0hz": "~10 % (fig 3-6)",
    "spring-1.5hz": "~10 % (fig 3-7)",
    "neighbor-link2-0.5hz": "still reasonable (fig 3-8)",
    "neighbor-link2-1.0hz": "degraded (fig 3-9)",
    "neighbor-link4-0.5hz": "very poor (fig 3-10)",
    "neighbor-link4-1.0hz": "very poor (fig 3-11)",
}

lines = ["# Reproducing the thesis", "",
         "Written by `tools/thesis-report` (rerun it to regenerate this page and `docs/img/`). "
         "Every figure is `finsim run --scenario NAME --controller C --json`; metrics after each "
         "scenario's settle time, force error = true rod force - reference. "
         f"Machine: {platform.machine()}, {platform.system()} {platform.release()}, release build. "
         "The plants and controllers were not tuned to match any number below.", ""]

lines += ["## Chapter 4 / Appendix B (`thesis-matlab` plant, Appendix B's estimates)", "",
          "Whole-run u range (the thesis plots u from t = 0): see the `full_u_lo`/`full_u_hi` JSON fields.", "", HEAD]
for name in ["thesis-slide2", "thesis-slide3"]:
    c = "slide2" if name.endswith("2") else "slide3"
    d = run("--scenario", name, plot=f"{name}.png")
    lines.append(row(f"{name} ({c}); thesis: {THESIS[name]}; whole-run u {d['full_u_lo']:.2f} .. {d['full_u_hi']:.2f}", d))
lines += ["", "![thesis-slide2](img/thesis-slide2.png)", "", "![thesis-slide3](img/thesis-slide3.png)", ""]

lines += ["## Every scenario with every controller", "",
          "`linear` is eq. 3.1 as transcribed; `linear-vcuuv` the same structure re-shaped for gain margin "
          "on `vcuuv` (`finsim loop`); `slide2`/`slide3` are Appendix B's, with the scenario's estimates "
          "(nominal data-sheet values on `vcuuv`).", "", HEAD]
for s in scenarios():
    for c in CONTROLLERS:
        d = run("--scenario", s["name"], "--controller", c)
        lines.append(row(f"{s['name']} / {c}" + (f" (thesis: {THESIS[s['name']]})" if c == "linear" else ""), d))
lines.append("")
for name in ["spring-1.0hz", "neighbor-link4-1.0hz"]:
    run("--scenario", name, "--controller", "linear", plot=f"{name}-linear.png")
    lines += [f"![{name} linear](img/{name}-linear.png)", ""]

lines += ["## slide3 with estimate errors (`thesis-slide3`)", "",
          "Thesis: estimates had to be within about 15 % of the truth, or u saturated.", "", HEAD]
for p in ["be", "kt", "vt", "a", "ps"]:
    for e in [-0.3, -0.15, 0.15, 0.3]:
        d = run("--scenario", "thesis-slide3", "--param-error", f"{p}={e}")
        lines.append(row(f"{p} {e:+.0%}", d))
lines.append("")

lines += ["## slide3 on the vehicle-like plant with Appendix B's ballpark estimates", "",
          "What the vehicle ran (`Vt = 0.02`, `Kt = 0.9 * 9.6e-9`, ...) on the `vcuuv` plant; the thesis "
          "reports it banged between the saturation limits.", "", HEAD]
for name in ["spring-0.5hz", "spring-1.0hz", "neighbor-link4-1.0hz"]:
    d = run("--scenario", name, "--controller", "slide3", "--estimates", "appendix-b",
            plot=f"{name}-slide3-appendix-b.png" if name == "spring-1.0hz" else None)
    lines.append(row(f"{name} / slide3 / appendix-b", d))
lines += ["", "![slide3 appendix-b](img/spring-1.0hz-slide3-appendix-b.png)", ""]

loop = subprocess.run([FINSIM, "loop"], check=True, capture_output=True, text=True).stdout
lines += ["## Linear loop margins on `vcuuv` link 3 (`finsim loop`)", "", "```", loop.rstrip(), "```", ""]
open(OUT, "w").write("\n".join(lines) + "\n")
print(f"wrote {OUT}")
