"""C and Python exports of a multi-loop (DDC) or gain-scheduled controller: the descriptions of
type ``"ddc"`` and ``"scheduled"`` (:mod:`jadrc.export.model`).

Each loop is the SISO export's loop (:func:`jadrc.export.c.loop_code`), its names suffixed
with the loop number.  A schedule keeps each loop's gains in its state and sets them every
sample, before the loop's step, from the filtered scheduling variable ``s``:

    s = s + a (v - s)         (v: the loop's reference or measurement; a = 1 - exp(-dt/tau))
    p = sign exp(interp(s, knots, log |p_knots|))   (held beyond the end knots)
    k_i = kc_i wc^(n+1-i),  L_j = sum_p lc_(j,p) g^p (g = 1 - exp(-wo dt), euler: wo),
    Bd = bd1 b0

The C API (``prefix = "jadrc"``, ``M`` loops; ``u`` in the plant's input order, the pairing
applied)::

    void jadrc_init(jadrc_state *s, const jadrc_real y0[M], const jadrc_real r0[M]);
    void jadrc_step(jadrc_state *s, const jadrc_real y[M], const jadrc_real r[M],
                    jadrc_real u[M]);
    void jadrc_init_bumpless(jadrc_state *s, const jadrc_real y[M], const jadrc_real u[M],
                             const jadrc_real r[M]);

A scheduled single loop keeps the scalar API of the SISO export, with ``r0`` in its init
(the reference-scheduled start).  The schedule's C needs ``<math.h>`` (``exp``, ``expm1``;
link with ``-lm``).
"""

from __future__ import annotations

__all__ = ["c_sources_multi", "python_multi"]


def _sched_c(e: dict, dl: dict, R: str, q: str, S: str, dt: float) -> str:
    """The C of loop ``q``'s gains at the scheduling variable (``gains{q}(S *s, R v)``)."""
    from .c import _arr, _num

    n = dl["order"]
    N = n + 1
    out = [f"static const {R} KC{q}[{n}] = {_arr(e['kc'])};",
           f"static const {R} LC{q}[{N}][{N}] = {{" + ", ".join(_arr(r) for r in e["lc"]) + "};",
           f"static const {R} BD1{q}[{N}] = {_arr(e['bd1'])};"]
    K = len(e["knots"])
    out.append(f"static const {R} KN{q}[{K}] = {_arr(e['knots'])};  /* the knots */")
    vals = []
    for k in ("wc", "wo", "b0"):
        p = e[k]
        if p["scheduled"]:
            out.append(f"static const {R} LOG_{k}{q}[{K}] = {_arr(p['log_abs'])};"
                       f"  /* log |{k}| at the knots */")
            sign = "-" if p["sign"] < 0 else ""
            vals.append(f"    const {R} {k} = {sign}interp_log(v, KN{q}, LOG_{k}{q}, {K});")
        else:
            vals.append(f"    const {R} {k} = {_num(p['value'])};")
    g = f"-expm1(-wo * {_num(dt)})" if e["g"] == "zoh" else "wo"
    out += [f"static void gains{q}({S} *s, {R} v)", "{"] + vals + [
        f"    const {R} g = {g};", f"    {R} w = 1, a;", "    int i, j;",
        f"    for (i = {n - 1}; i >= 0; --i) {{ w *= wc; s->K[i] = KC{q}[i] * w; }}",
        f"    for (i = 0; i < {N}; ++i) {{",
        "        a = 0;", f"        for (j = {N - 1}; j >= 0; --j) a = (a + LC{q}[i][j]) * g;",
        "        s->L[i] = a;", "    }",
        f"    for (i = 0; i < {N}; ++i) s->BD[i] = BD1{q}[i] * b0;", "    s->B0 = b0;", "}"]
    return "\n".join(out) + "\n"


_INTERP_C = """static %(R)s interp_log(%(R)s v, const %(R)s *kn, const %(R)s *lt, int n)
{
    int i = 0;
    if (v <= kn[0]) return exp(lt[0]);
    if (v >= kn[n - 1]) return exp(lt[n - 1]);
    while (v >= kn[i + 1]) ++i;
    return exp(lt[i] + (v - kn[i]) / (kn[i + 1] - kn[i]) * (lt[i + 1] - lt[i]));
}
"""


def c_sources_multi(d: dict, precision: str, p: str) -> dict:
    from .c import _comment, _num, loop_code

    R = f"{p}_real"
    M = d["n_loops"]
    sch = d.get("schedule")
    siso = d["base"] == "ladrc"
    types, bodies, loops = [], [], []
    if sch:
        bodies.append(_INTERP_C % {"R": R})
    for i, dl in enumerate(d["loops"]):
        q, S = f"_{i + 1}", f"{p}_loop{i + 1}_state"
        fields, body = loop_code(dl, R, q, S, sched=sch is not None)
        types.append("typedef struct {\n" + "".join(f"    {f}\n" for f in fields) + f"}} {S};\n")
        bodies.append(body)
        if sch:
            bodies.append(_sched_c(sch["loops"][i], dl, R, q, S, d["dt"]))
        loops.append((q, S))
    top = [f"{S} loop{q[1:]};" for q, S in loops]
    if sch:
        top.append(f"{R} sv[{M}];  /* the filtered scheduling variables */")
    types.append("typedef struct {\n" + "".join(f"    {f}\n" for f in top) + f"}} {p}_state;\n")
    if siso:
        sig = {"init": f"void {p}_init({p}_state *s, {R} y0, {R} r0)",
               "bump": f"void {p}_init_bumpless({p}_state *s, {R} y, {R} u, {R} r)",
               "step": f"{R} {p}_step({p}_state *s, {R} y, {R} r)"}
        ix = ""
    else:
        sig = {"init": f"void {p}_init({p}_state *s, const {R} y0[{M}], const {R} r0[{M}])",
               "bump": f"void {p}_init_bumpless({p}_state *s, const {R} y[{M}], "
                       f"const {R} u[{M}], const {R} r[{M}])",
               "step": f"void {p}_step({p}_state *s, const {R} y[{M}], const {R} r[{M}], "
                       f"{R} u[{M}])"}
        ix = "[{i}]"
    ref = sch is not None and sch["variable"] == "reference"
    init, bump, step = ([sig[k], "{"] for k in ("init", "bump", "step"))
    for i, (q, _) in enumerate(loops):
        at = ix.format(i=i)
        uj = "u" if siso else f"u[{d['pairing'][i]}]"
        st = f"&s->loop{q[1:]}"
        if sch:
            init += [f"    s->sv[{i}] = {'r0' if ref else 'y0'}{at};",
                     f"    gains{q}({st}, s->sv[{i}]);"]
            bump += [f"    s->sv[{i}] = {'r' if ref else 'y'}{at};",
                     f"    gains{q}({st}, s->sv[{i}]);"]
            step += [f"    s->sv[{i}] = s->sv[{i}] + {_num(sch['filter_gain'])} * "
                     f"({'r' if ref else 'y'}{at} - s->sv[{i}]);",
                     f"    gains{q}({st}, s->sv[{i}]);"]
        init.append(f"    loop_init{q}({st}, y0{at}, r0{at});")
        bump.append(f"    loop_bumpless{q}({st}, y{at}, {uj}, r{at});")
        step.append(f"    {'return ' if siso else uj + ' = '}loop_step{q}({st}, y{at}, r{at});")
    for f in (init, bump, step):
        f.append("}")
    guard = f"{p.upper()}_CONTROLLER_H"
    what = (f"{M} loops (DDC), u in the plant's input order (pairing {d['pairing']})"
            if not siso else "one loop")
    header = (_comment(d) + f"#ifndef {guard}\n#define {guard}\n\n"
              f"typedef {precision} {R};\n\n"
              f"#define {p.upper()}_DT {_num(d['dt'])}  /* sample time */\n"
              + ("" if siso else f"#define {p.upper()}_LOOPS {M}\n") + "\n"
              + "\n".join(types) + "\n"
              f"/* {what}: at rest with the outputs y0 (the last controls 0), the schedule at "
              f"the references r0 */\n{sig['init']};\n"
              f"/* one sample: the measurements y and the references r -> the controls */\n"
              f"{sig['step']};\n"
              f"/* take over a running loop (outputs y, controls u, references r) without a "
              f"bump */\n{sig['bump']};\n\n#endif /* {guard} */\n")
    source = (_comment(d) + (("#include <math.h>\n" if sch else "")
                             + f'#include "{p}_controller.h"\n\n')
              + "\n".join(bodies) + "\n" + "\n\n".join("\n".join(f) for f in (init, bump, step))
              + "\n")
    return {f"{p}_controller.h": header, f"{p}_controller.c": source}


_INTERP_PY = '''

def _interp_log(v, kn, lt):
    """exp of the piecewise-linear interpolation of lt at v (held beyond the ends)."""
    if v <= kn[0]:
        return math.exp(lt[0])
    if v >= kn[-1]:
        return math.exp(lt[-1])
    i = 0
    while v >= kn[i + 1]:
        i += 1
    return math.exp(lt[i] + (v - kn[i]) / (kn[i + 1] - kn[i]) * (lt[i + 1] - lt[i]))
'''


def _sched_py(e: dict, dt: float) -> list:
    out = [f"    KC = {e['kc']!r}", f"    LC = {e['lc']!r}", f"    BD1 = {e['bd1']!r}", "",
           "    def set_gains(self, v):",
           '        """The gains at the scheduling variable v."""']
    for k in ("wc", "wo", "b0"):
        p = e[k]
        if p["scheduled"]:
            sign = "-" if p["sign"] < 0 else ""
            out.append(f"        {k} = {sign}_interp_log(v, {e['knots']!r}, {p['log_abs']!r})")
        else:
            out.append(f"        {k} = {p['value']!r}")
    g = f"-math.expm1(-wo * {dt!r})" if e["g"] == "zoh" else "wo"
    out += [f"        g = {g}", "        K, w = [0.0] * len(self.KC), 1.0",
            "        for i in range(len(K) - 1, -1, -1):", "            w *= wc",
            "            K[i] = self.KC[i] * w", "        L = []", "        for row in self.LC:",
            "            a = 0.0", "            for c in reversed(row):",
            "                a = (a + c) * g", "            L.append(a)",
            "        self.K, self.L = K, L", "        self.BD = [c * b0 for c in self.BD1]",
            "        self.B0 = b0"]
    return out


def python_multi(d: dict) -> str:
    from .python import loop_class, module_head

    sch = d.get("schedule")
    M = d["n_loops"]
    siso = d["base"] == "ladrc"
    out = module_head(d)
    if sch:
        out.insert(1, "import math")
        out.insert(2, "")
        out += _INTERP_PY.split("\n")
    for i, dl in enumerate(d["loops"]):
        out += ["", ""] + loop_class(dl, f"_Loop{i + 1}")
        if sch:
            out += [""] + _sched_py(sch["loops"][i], d["dt"])
    ref = sch is not None and sch["variable"] == "reference"
    fa = None if sch is None else sch["filter_gain"]
    pair = d["pairing"]
    doc = ("One loop with a gain schedule: scalars y, r, u." if siso else
           f"{M} loops (DDC): lists y and r of {M}, u in the plant's input order (pairing "
           f"{pair}).")
    out += ["", "", "class Controller:", f'    """{doc}"""', "",
            f"    LOOPS = ({', '.join(f'_Loop{i + 1}' for i in range(M))},)",
            f"    PAIRING = {pair!r}", "",
            "    def __init__(self, y0=0.0, r0=0.0):", "        self.init(y0, r0)", "",
            "    @staticmethod", "    def _vec(v):",
            f"        return [float(x) for x in v] if hasattr(v, '__len__') else [float(v)] * {M}",
            "", "    def init(self, y0=0.0, r0=0.0):",
            '        """At rest with the outputs y0, the schedule at the references r0."""',
            "        y0, r0 = self._vec(y0), self._vec(r0)",
            "        self.loops = [Loop(a) for Loop, a in zip(self.LOOPS, y0)]"]
    if sch:
        out += [f"        self.sv = {'r0' if ref else 'y0'}",
                "        for lp, s in zip(self.loops, self.sv):", "            lp.set_gains(s)"]
    out += ["        for lp, a, b in zip(self.loops, y0, r0):", "            lp.init(a, b)", "",
            "    def init_bumpless(self, y, u, r):",
            '        """Take over a running loop without a bump in u."""',
            "        y, u, r = self._vec(y), self._vec(u), self._vec(r)"]
    if sch:
        out += [f"        self.sv = list({'r' if ref else 'y'})",
                "        for lp, s in zip(self.loops, self.sv):", "            lp.set_gains(s)"]
    out += ["        for i, lp in enumerate(self.loops):",
            "            lp.init_bumpless(y[i], u[self.PAIRING[i]], r[i])", "",
            "    def step(self, y, r):",
            '        """One sample: the measurements y and references r -> the controls."""',
            "        y, r = self._vec(y), self._vec(r)", f"        u = [0.0] * {M}",
            "        for i, lp in enumerate(self.loops):"]
    if sch:
        out += [f"            self.sv[i] = self.sv[i] + {fa!r} * ({'r' if ref else 'y'}[i] - "
                "self.sv[i])", "            lp.set_gains(self.sv[i])"]
    out += ["            u[self.PAIRING[i]] = lp.step(y[i], r[i])",
            f"        return {'u[0]' if siso else 'u'}"]
    return "\n".join(out) + "\n"
