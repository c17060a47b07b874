"""Static checks of a compiled ISR: float32 purity, integer-only code, no allocation.

A float32 ISR must compute in float32 end to end (numba silently promotes `float32 * 0.5`
to float64); a fixed-point ISR must contain no floating-point operation at all; no ISR may
allocate (NRT_MemInfo_alloc / NRT_Allocate) or run in object mode. These are properties of
the machine code, so this module reads what numba compiled: the optimised LLVM IR of each
compiled signature (`dispatcher.inspect_llvm()`), and for float64 also the x86 assembly
(`inspect_asm()`, cvtss2sd, mulsd, ...), restricted to the ISR's own function and every
function it calls (numba's wrappers, the cpython/cfunc entry points, NRT refcounting and
exception plumbing are left out).

Where it sits: used by tests and by the harness's ISR checks (firmware/isr.py declares the
ISRs; `check_isr(spec, inputs, state, params, outputs)` compiles one for its real argument
types, the (1,) record arrays of docs/architecture.md, and runs the checks its declared
arithmetic asks for). Imports numba and numpy only.

Code loaded from numba's on-disk cache carries no IR; such a signature is recompiled once
in memory (same options, no cache) for the inspection, which gives the same code.
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass

import numba
import numpy as np

__all__ = [
    "float64_operations",
    "float_operations",
    "allocations",
    "object_mode_signatures",
    "assert_float32_pure",
    "assert_integer_only",
    "assert_no_allocation",
    "check_isr",
]

# numba's boilerplate around (not inside) the ISR: Python/C entry wrappers, runtime.
_BOILERPLATE_PREFIXES = ("_ZN7cpython", "cfunc.", "NRT_", "numba_", "Py", "_Py")

_DEFINE = re.compile(r'^define\b[^@]*@("[^"]+"|[-\w.$]+)\(')
_CALLEE = re.compile(r'\b(?:call|invoke)\b[^@]*@("[^"]+"|[-\w.$]+)\(')

# double precision in IR: the type (covers constants, loads, ops, fpext ... to double) and
# f64 intrinsics; long double types too.
_IR_FLOAT64 = re.compile(r"\b(?:double|fp128|x86_fp80|ppc_fp128)\b|\.f64\b|\.v\d+f64\b")
# any floating point in IR: the types and the floating-point instructions.
_IR_FLOAT_ANY = re.compile(
    r"\b(?:half|bfloat|float|double|fp128|x86_fp80|ppc_fp128)\b"
    r"|\b(?:fadd|fsub|fmul|fdiv|frem|fneg|fcmp|fpext|fptrunc|sitofp|uitofp|fptosi|fptoui)\b"
    r"|\.f(?:16|32|64|80|128)\b"
)
# heap allocation through numba's runtime or libc.
_IR_ALLOC = re.compile(
    r"@(?:NRT_MemInfo_alloc\w*|NRT_Allocate\w*|NRT_MemInfo_new\w*|NRT_MemInfo_varsize_alloc\w*"
    r"|NRT_MemInfo_varsize_realloc\w*|malloc|calloc|realloc|PyMem_\w*alloc\w*)\("
)
# double precision in x86 assembly: scalar/packed double instructions and conversions
# (mnemonics ending in sd/pd, but not the packed-integer p... ones such as vpcmpd).
_ASM_FLOAT64 = re.compile(
    r"^\s*(v?(?:cvtss2sd|cvtsd2ss|cvtsi2sd[lq]?|cvtusi2sd[lq]?|cvttsd2u?si[lq]?|cvtsd2u?si[lq]?"
    r"|cvtps2pd|cvtpd2ps|cvtdq2pd|cvttpd2dq|cvtpd2dq|(?!p)[a-z0-9]+(?:sd|pd)))\b"
)
_ASM_LABEL = re.compile(r'^("[^"]+"|[-\w.$]+):')


@dataclass(frozen=True)
class _Compiled:
    """One compiled signature of a dispatcher, ready for inspection."""

    signature: tuple
    root: str  # the LLVM name of the ISR's own function
    ir: str
    library: object
    objectmode: bool


_FRESH: dict[int, object] = {}  # id(dispatcher) -> uncached twin, for cache-loaded code


def _name_of(dispatcher) -> str:
    spec = getattr(dispatcher, "isr_spec", None)
    if spec is not None:
        return spec.name
    return getattr(dispatcher.py_func, "__qualname__", repr(dispatcher))


def _check_dispatcher(dispatcher) -> None:
    if not (hasattr(dispatcher, "py_func") and hasattr(dispatcher, "overloads")
            and hasattr(dispatcher, "compile")):
        raise ValueError(f"purity check: {dispatcher!r} is not a numba dispatcher (an @njit function)")


def _fresh_twin(dispatcher):
    """The same function compiled with the same options but without the disk cache."""
    twin = _FRESH.get(id(dispatcher))
    if twin is None or twin.py_func is not dispatcher.py_func:
        opts = {k: v for k, v in dispatcher.targetoptions.items() if k not in ("cache", "nopython")}
        if opts.pop("forceobj", False) or not dispatcher.targetoptions.get("nopython", True):
            twin = numba.jit(forceobj=True, **opts)(dispatcher.py_func)
        else:
            twin = numba.njit(**opts)(dispatcher.py_func)
        _FRESH[id(dispatcher)] = twin
    return twin


def _compiled(dispatcher, signature=None) -> list[_Compiled]:
    """Every compiled signature (or just `signature`, compiled if need be), with its IR."""
    _check_dispatcher(dispatcher)
    if signature is not None:
        sig = tuple(signature)
        if sig not in dispatcher.overloads:
            dispatcher.compile(sig)
        sigs = [sig]
    else:
        sigs = list(dispatcher.signatures)
    if not sigs:
        raise ValueError(
            f"purity check of {_name_of(dispatcher)!r}: nothing compiled yet; call it once, "
            "pass signature=, or use check_isr() with example arrays"
        )
    out = []
    for sig in sigs:
        cres = dispatcher.overloads[sig]
        if getattr(cres.library, "_disable_inspection", False):  # loaded from the disk cache
            twin = _fresh_twin(dispatcher)
            twin.compile(sig)
            cres = twin.overloads[sig]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ir = cres.library.get_llvm_str()
        out.append(_Compiled(sig, cres.fndesc.llvm_func_name, ir, cres.library, bool(cres.objectmode)))
    return out


def _functions(ir: str) -> dict[str, list[str]]:
    """Function name -> body lines, for every function defined in the module."""
    funcs: dict[str, list[str]] = {}
    current = None
    for line in ir.splitlines():
        if current is None:
            m = _DEFINE.match(line)
            if m:
                current = m.group(1).strip('"')
                funcs[current] = []
        elif line.startswith("}"):
            current = None
        else:
            funcs[current].append(line)
    return funcs


def _is_boilerplate(name: str) -> bool:
    return name.startswith(_BOILERPLATE_PREFIXES)


def _reachable(funcs: dict[str, list[str]], root: str) -> list[str]:
    """The root and every defined, non-boilerplate function it calls, transitively."""
    if root not in funcs:
        raise RuntimeError(f"purity check: function {root!r} not found in the compiled module")
    seen = [root]
    todo = [root]
    while todo:
        for line in funcs[todo.pop()]:
            for callee in _CALLEE.findall(line):
                callee = callee.strip('"')
                if callee in funcs and callee not in seen and not _is_boilerplate(callee):
                    seen.append(callee)
                    todo.append(callee)
    return seen


def short_name(llvm_name: str) -> str:
    """A readable name from numba's mangled one: _ZN8firmware5fixed5add16B... -> firmware.fixed.add16."""
    if not llvm_name.startswith("_ZN"):
        return llvm_name
    s, parts = llvm_name[3:], []
    while s and s[0].isdigit():
        digits = re.match(r"\d+", s).group(0)
        n = int(digits)
        parts.append(s[len(digits):len(digits) + n])
        s = s[len(digits) + n:]
    return ".".join(parts) or llvm_name


def _ir_matches(c: _Compiled, pattern: re.Pattern) -> list[str]:
    funcs = _functions(c.ir)
    found = []
    for name in _reachable(funcs, c.root):
        for line in funcs[name]:
            code = line.split(";", 1)[0].strip()  # drop comments (e.g. "; preds = ...")
            if not code or code.endswith(":"):
                continue
            if pattern.search(code):
                found.append(f"{short_name(name)}: {code}")
    return found


def _asm_float64(c: _Compiled) -> list[str]:
    """Double-precision x86 instructions in the sections of the reachable functions."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        asm = c.library.get_asm_str()
    wanted = set(_reachable(_functions(c.ir), c.root))
    found, current = [], None
    for line in asm.splitlines():
        m = _ASM_LABEL.match(line)
        if m and not m.group(1).startswith(".L"):
            current = m.group(1).strip('"')
            continue
        if current in wanted:
            code = line.split("#", 1)[0].rstrip()
            if _ASM_FLOAT64.match(code):
                found.append(f"{short_name(current)}: asm {code.strip()}")
    return found


# ---------------------------------------------------------------- queries


def float64_operations(dispatcher, signature=None, asm: bool = True) -> list[str]:
    """Every double-precision IR line (and, with asm=True, x86 instruction) of the ISR.

    Looks at the ISR's own function and every function it calls, for each compiled
    signature (or just `signature`). Each entry is "function: code".
    """
    found = []
    for c in _compiled(dispatcher, signature):
        found += _ir_matches(c, _IR_FLOAT64)
        if asm:
            found += _asm_float64(c)
    return found


def float_operations(dispatcher, signature=None) -> list[str]:
    """Every IR line of the ISR (and its callees) that touches a floating-point type."""
    found = []
    for c in _compiled(dispatcher, signature):
        found += _ir_matches(c, _IR_FLOAT_ANY)
    return found


def allocations(dispatcher, signature=None) -> list[str]:
    """Every heap-allocation call (NRT_MemInfo_alloc*, NRT_Allocate*, malloc...) of the ISR."""
    found = []
    for c in _compiled(dispatcher, signature):
        found += _ir_matches(c, _IR_ALLOC)
    return found


def object_mode_signatures(dispatcher, signature=None) -> list[tuple]:
    """The signatures that numba compiled in object mode (Python objects, not machine code)."""
    return [c.signature for c in _compiled(dispatcher, signature) if c.objectmode]


# ---------------------------------------------------------------- assertions


def _fail(name: str, what: str, found: list[str], hint: str, limit: int = 5) -> None:
    quoted = "\n".join(f"    {line}" for line in found[:limit])
    more = f"\n    ... and {len(found) - limit} more" if len(found) > limit else ""
    raise AssertionError(
        f"ISR {name!r}: {len(found)} {what} in its compiled code; {hint}\n"
        f"  first:\n{quoted}{more}"
    )


def _assert_nopython(dispatcher, signature, name) -> None:
    sigs = object_mode_signatures(dispatcher, signature)
    if sigs:
        raise AssertionError(
            f"ISR {name or _name_of(dispatcher)!r}: compiled in object mode for {sigs[0]}; "
            "an ISR must be nopython code (numba.njit)"
        )


def assert_float32_pure(dispatcher, signature=None, name: str | None = None) -> None:
    """AssertionError naming the ISR and quoting the lines if any float64 operation is compiled."""
    _assert_nopython(dispatcher, signature, name)
    found = float64_operations(dispatcher, signature)
    if found:
        _fail(name or _name_of(dispatcher), "double-precision operation(s)", found,
              "float32 code needs np.float32 constants (float32 * 0.5 is float64) "
              "and float32-preserving functions (np.sin, not math.sin).")


def assert_integer_only(dispatcher, signature=None, name: str | None = None) -> None:
    """AssertionError if the (fixed-point) ISR compiles any floating-point operation."""
    _assert_nopython(dispatcher, signature, name)
    found = float_operations(dispatcher, signature)
    if found:
        _fail(name or _name_of(dispatcher), "floating-point operation(s)", found,
              "a fixed-point ISR must use integer arithmetic only (firmware/fixed.py).")


def assert_no_allocation(dispatcher, signature=None, name: str | None = None) -> None:
    """AssertionError if the ISR allocates on the heap (np.zeros, np.empty, array arithmetic)."""
    _assert_nopython(dispatcher, signature, name)
    found = allocations(dispatcher, signature)
    if found:
        _fail(name or _name_of(dispatcher), "heap allocation(s)", found,
              "an ISR must not allocate: keep buffers in its state record.")


def check_isr(isr, inputs, state, params, outputs) -> None:
    """Compile an ISR for its real argument types and run the checks its arithmetic asks for.

    `isr`: an IsrSpec (firmware/isr.py) or a dispatcher carrying `.isr_spec`. The four
    arguments are example (1,) record arrays (firmware.board.new_inputs() etc.). Checks:
    nopython, no allocation, and float32 purity ("float32") or integer only ("fixed").
    Nothing is executed. Raises ValueError on bad arguments, AssertionError on a failed check.
    """
    spec = getattr(isr, "isr_spec", isr)
    dispatcher = getattr(spec, "dispatcher", None)
    if dispatcher is None or not hasattr(spec, "arithmetic"):
        raise ValueError(f"check_isr: expected an IsrSpec or a declared ISR, got {isr!r}")
    _check_dispatcher(dispatcher)
    for arg_name, arr in (("inputs", inputs), ("state", state), ("params", params), ("outputs", outputs)):
        if not isinstance(arr, np.ndarray) or arr.dtype.names is None or arr.shape != (1,):
            got = f"shape {arr.shape} dtype {arr.dtype}" if isinstance(arr, np.ndarray) else type(arr).__name__
            raise ValueError(f"check_isr {spec.name!r}: {arg_name} must be a (1,) numpy record array, got {got}")
    signature = tuple(numba.typeof(a) for a in (inputs, state, params, outputs))
    dispatcher.compile(signature)
    assert_no_allocation(dispatcher, signature, spec.name)
    if spec.arithmetic == "float32":
        assert_float32_pure(dispatcher, signature, spec.name)
    elif spec.arithmetic == "fixed":
        assert_integer_only(dispatcher, signature, spec.name)
    else:
        raise ValueError(f"check_isr {spec.name!r}: unknown arithmetic {spec.arithmetic!r}")
