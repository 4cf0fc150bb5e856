"""Run an SSP package in Ecos (ecospy) and write what it read: the script of a subprocess.

``python tests/ecos_runner.py SPEC.json OUT.json``. SPEC holds ``ssp`` (the package),
``step`` [s], ``n_steps``, ``parameter_set`` (the name given to Ecos' ``init``, or null),
``record`` (Real variables ``instance::name`` read after init and after every step) and
``read`` (``{"real"|"integer"|"bool"|"string": [identifiers]}``, read once after init). OUT gets
``time`` (Ecos' clock after each step, init's first), ``values`` (one row per sample, in the
order of ``record``), ``read`` (by identifier), and ``error`` (null, or where and why Ecos
stopped: the rows up to then are kept).

A script and not a test: ecospy's library needs oneTBB (``libtbb.so.12``, the PyPI package
``tbb``) on the loader's path when it is loaded, and ``LD_LIBRARY_PATH`` is read once, at the
start of a process; the test starts this script with it set (tests/test_ssp_ecos.py).
"""

import json
import sys


def main(spec_path, out_path):
    with open(spec_path, encoding="utf-8") as f:
        spec = json.load(f)
    from ecospy import EcosLib, EcosSimulation
    EcosLib.set_log_level("err")
    out = {"time": [], "values": [], "read": {}, "error": None}
    sim = EcosSimulation(step_size=float(spec["step"]), ssp_path=spec["ssp"])
    try:
        if not sim.init(0.0, spec["parameter_set"]):
            out["error"] = f"init: {EcosLib.get_last_error()}"
            return out
        getters = {"real": sim.get_real, "integer": sim.get_integer, "bool": sim.get_bool,
                   "string": sim.get_string}
        for kind, ids in spec.get("read", {}).items():
            for ident in ids:
                out["read"][ident] = getters[kind](ident)
        rec = spec["record"]

        def sample():
            out["time"].append(sim.get_time())
            out["values"].append([sim.get_real(r) for r in rec])

        sample()
        for i in range(int(spec["n_steps"])):
            before = sim.get_time()
            t = sim.step(1)
            if not t > before:
                out["error"] = f"step {i + 1} from t = {before:g} s did not advance: " \
                               f"{EcosLib.get_last_error()}"
                break
            sample()
        sim.terminate()
    except Exception as e:                     # ecospy raises plain Exceptions
        out["error"] = f"{type(e).__name__}: {e}"
    finally:
        with open(out_path, "w", encoding="utf-8") as f:
            json.dump(out, f)
        sim.free()
    return out


if __name__ == "__main__":
    main(*sys.argv[1:3])
