"""The C firmware kit: host time per sample, and flash/RAM on a Cortex-M4F.

    .venv/bin/python benchmarks/bench_firmware.py

1. Host: compiles ``firmware/tools/bench.c`` with the kit (``cc -O2``, float and
   double builds) and prints ns per observer step (fixed step; every step
   different, so each recomputes its coefficients), per coefficient
   recomputation, per improved-estimator step (fixed and jittered steps) and
   per SENSOR/ESTIMATE frame.  Host ns are a proxy only.
2. Cortex-M4F (when ``arm-none-eabi-gcc`` is on the PATH): compiles each part
   with ``-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os
   -ffunction-sections -fdata-sections`` and prints its object size, then links
   ``firmware/example`` (the main loop, stub board) with
   ``--specs=nosys.specs -Wl,--gc-sections`` once per combination (no kit,
   link, paper estimator, improved estimator, and their sums) to show what each
   part really adds to flash and RAM, libm and libgcc included; then static
   counts of the instructions of ``ebike_observer_step`` and
   ``ebike_improved_step`` from the disassembly.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware"
KIT = [FW / "ebike_link.c", FW / "ebike_estimator.c", FW / "ebike_improved.c", FW / "ebike_wire.c"]
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
ARM = ["-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-Os",
       "-ffunction-sections", "-fdata-sections"]
ARM_LINK = ["--specs=nosys.specs", "-Wl,--gc-sections"]
#: firmware/example builds: the defines of each, and what it holds
IMAGES = {
    "no kit": ["-DEXAMPLE_NO_LINK", "-DEXAMPLE_NO_ESTIMATOR"],
    "link only": ["-DEXAMPLE_NO_ESTIMATOR"],
    "paper only": ["-DEXAMPLE_NO_LINK"],
    "improved only": ["-DEXAMPLE_NO_LINK", "-DEXAMPLE_IMPROVED"],
    "link + paper": [],
    "link + improved": ["-DEXAMPLE_IMPROVED"],
    "link + both": ["-DEXAMPLE_BOTH"],
}


def run(cmd: list[str], **kw) -> str:
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, **kw)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stdout}{done.stderr}")
    return done.stdout


def host_mhz() -> float | None:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    m = re.search(r"cpu MHz\s*:\s*([\d.]+)", text)
    return float(m.group(1)) if m else None


def host(tmp: Path) -> None:
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        print("host: no C compiler, skipped")
        return
    mhz = host_mhz()
    print(f"host: {cc} -O2, {mhz or '?'} MHz (ns per call, best of 5 runs of 200 000)")
    for variant, defines in (("float", []), ("double", ["-DEBIKE_USE_DOUBLE"])):
        exe = tmp / f"bench_{variant}"
        run([cc, *STRICT, "-O2", *defines, f"-I{FW}", str(FW / "tools" / "bench.c"),
             *map(str, KIT), "-lm", "-o", str(exe)])
        figures = dict(line.split() for line in run([str(exe)]).splitlines() if line.strip())
        cycles = (f", ~{float(figures['step_fixed_ns']) * mhz / 1000:.0f} host cycles"
                  if mhz else "")
        print(f"  {variant:6s} step {figures['step_fixed_ns']} ns{cycles}; "
              f"varying steps {figures['step_varying_ns']} ns "
              f"({figures['recomputes_per_step']} recomputes/step); "
              f"recompute alone {figures['coef_recompute_ns']} ns; "
              f"SENSOR frame {figures['sensor_frame_ns']} ns, "
              f"ESTIMATE frame {figures['estimate_frame_ns']} ns; "
              f"sizeof(ebike_observer) {figures['sizeof_observer']} B")
        print(f"  {variant:6s} improved step {figures['improved_fixed_ns']} ns, jittered steps "
              f"{figures['improved_varying_ns']} ns; "
              f"sizeof(ebike_improved) {figures['sizeof_improved']} B")


def size_of(path: Path) -> tuple[int, int, int]:
    """(text, data, bss) from arm-none-eabi-size."""
    last = run(["arm-none-eabi-size", str(path)]).splitlines()[-1].split()
    return int(last[0]), int(last[1]), int(last[2])


def cortex_m4(tmp: Path) -> None:
    gcc = shutil.which("arm-none-eabi-gcc")
    if gcc is None:
        print("cortex-m4f: arm-none-eabi-gcc not found, skipped "
              "(apt-get install gcc-arm-none-eabi)")
        return
    version = run([gcc, "--version"]).splitlines()[0]
    print(f"cortex-m4f: {version}\n  flags: {' '.join(ARM)}")
    print("  objects (text/data/bss bytes):")
    objects = {}
    for src in [*KIT, FW / "example" / "main.c"]:
        obj = tmp / (src.stem + ".o")
        run([gcc, *STRICT, "-Wdouble-promotion", *ARM, f"-I{FW}", "-c", str(src), "-o",
             str(obj)])
        objects[src.name] = obj
        t, d, b = size_of(obj)
        print(f"    {src.name:18s} {t:6d} {d:5d} {b:5d}")
    print("  linked example (firmware/example, stub board), " + " ".join(ARM_LINK) + ":")
    images = {}
    for name, defines in IMAGES.items():
        elf = tmp / elf_name(name)
        run([gcc, *STRICT, *ARM, *defines, "-DBOARD_STUB_NO_STDIO", f"-I{FW}",
             str(FW / "example" / "main.c"), str(FW / "example" / "board_stub.c"),
             *map(str, KIT), *ARM_LINK, "-lm", "-o", str(elf)])
        images[name] = size_of(elf)
    base = images["no kit"]
    for name, (t, d, b) in images.items():
        extra = "" if name == "no kit" else (
            f"  -> adds flash {t + d - base[0] - base[1]} B, RAM {d + b - base[1] - base[2]} B")
        print(f"    {name:17s} text {t:6d} data {d:5d} bss {b:5d}{extra}")
    kit_names = set()
    for src in KIT:
        kit_names |= set(symbols(objects[src.name]))
    base_syms = symbols(tmp / "no_kit.elf")
    for label in list(IMAGES)[1:]:
        added = {k: v for k, v in symbols(tmp / elf_name(label)).items() if k not in base_syms}
        kit = sum(v for k, v in added.items() if k in kit_names)
        lib = {k: v for k, v in added.items() if k not in kit_names}
        top = ", ".join(f"{k} {v}" for k, v in sorted(lib.items(), key=lambda kv: -kv[1])[:8])
        print(f"    {label}: flash in kit functions {kit} B, in libc/libm and the example's "
              f"glue {sum(lib.values())} B ({top})")
    both = tmp / elf_name("link + both")
    step_report(both, "ebike_observer_step", skip={"ebike_step_coef_compute"})
    step_report(both, "ebike_improved_step", skip={"ebike_level_rotation"})  # once, at levelling
    funcs = symbols(both)
    big = sorted(((v, k) for k, v in funcs.items() if k.startswith(("ebike_", "r_", "track_"))),
                 reverse=True)[:10]
    print("  biggest kit functions (link + both): " + ", ".join(f"{k} {v}" for v, k in big))


def elf_name(image: str) -> str:
    return image.replace(" ", "_").replace("+", "and") + ".elf"


def symbols(path: Path) -> dict[str, int]:
    """Sized flash symbols (code and read-only data, not RAM) of an object or image."""
    out: dict[str, int] = {}
    for line in run(["arm-none-eabi-nm", "-S", "--size-sort", str(path)]).splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] not in "bBdD":
            out[parts[3]] = out.get(parts[3], 0) + int(parts[1], 16)
    return out


def function_sizes(dis: str) -> dict[str, list[str]]:
    """Instruction mnemonics of every function in an ``objdump -d`` listing."""
    out: dict[str, list[str]] = {}
    for m in re.finditer(r"<([\w.]+)>:\n(.*?)(?:\n\n|\Z)", dis, re.S):
        out[m.group(1)] = [ln.split("\t")[1].strip() for ln in m.group(2).splitlines()
                           if ln.count("\t") >= 1 and len(ln.split("\t")) > 1]
    return out


def step_report(elf: Path, step: str, skip: frozenset[str] | set[str] = frozenset()) -> None:
    """Static instruction counts of a step function and what it calls (no simulator);
    ``skip``: callees off the hot path (the coefficient recomputation)."""
    dis = run(["arm-none-eabi-objdump", "-d", "--no-show-raw-insn", str(elf)])
    funcs = function_sizes(dis)
    body = funcs.get(step)
    if not body:
        print(f"  {step} not found in the disassembly")
        return
    m = re.search(rf"<{step}>:\n(.*?)(?:\n\n|\Z)", dis, re.S)
    calls = re.findall(r"\tbl\s+\w+ <([\w.]+)>", m.group(1))
    vfp = sum(op.startswith("v") for op in body)
    slow = sum(op.startswith(("vdiv", "vsqrt")) for op in body)
    print(f"  {step}: {len(body)} instructions (all branches), {vfp} FPU "
          f"({slow} vdiv/vsqrt, 14 cycles each); calls per sample: "
          + ", ".join(f"{c} x{calls.count(c)}" for c in sorted(set(calls))))
    # the hot path: every call but the coefficient recomputation, each callee counted whole
    callees = {"atan2f": ("atan2f", "__ieee754_atan2f", "atanf"),
               "sqrtf": ("sqrtf", "__ieee754_sqrtf")}
    total = len(body)
    for c in set(calls) - set(skip):
        n = sum(len(funcs.get(f, [])) for f in callees.get(c, (c,)))
        total += n * calls.count(c)
    print(f"  {step} hot path (no restart), static upper bound: {total} instructions "
          f"(every instruction of each callee counted once per call)")


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="bench-firmware-") as d:
        tmp = Path(d)
        host(tmp)
        cortex_m4(tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
