"""numba kernels compiled ahead of time, so that a process need not start numba.

numba's JIT with its on-disk cache costs every process about 0.6 s before the first
kernel runs: importing numba (about 0.18 s), building its typing and target context on
the first kernel it loads (about 0.25 s), then about 0.02 s for each further kernel. A
`KernelSet` compiles the kernels of one module once per environment with `numba.pycc`
into an extension module in the user's cache folder (`cache_root`); later processes
import that (under a millisecond) and never import numba.

- **What is compiled**: each kernel for one signature, the one the pipeline calls it
  with (C-contiguous float64 and int64 arrays). The exported function only forwards its
  arguments to the module's own `@njit` function, which is compiled with its own
  options (error model, fastmath), for this machine's CPU as numba's JIT compiles it:
  the same code, the same results (`tests/test_kernels_aot.py` checks them bit for bit).
- **When**: on the first use of a kernel set in an environment whose cache holds no
  build for it (its key hashes the module's source, this file, the signatures, the
  numba, llvmlite, NumPy and Python versions, numba's NUMBA_* settings and the CPU).
  About 20 s for both of the pipeline's sets on the development machine, once; a
  message on stderr says so.
- **Falling back to the JIT**: a call whose arguments do not match the compiled
  signature (a float32 or strided array, say) runs under numba's JIT instead, with the
  same result. Where the build fails (no C compiler, a numba without `pycc`) the
  failure is recorded beside the build (``.failed``, not retried for that key; the
  warning names the file to delete to try again); where the cache cannot be written
  nothing is built or recorded. Either way a warning says why (once per process) and
  every kernel runs under the JIT, as before. ``VAIC_KERNELS=jit`` skips the
  ahead-of-time build altogether.
- **Only its own builds are loaded**: a compiled module runs as code in the process, so
  one whose file or folder belongs to another user, or is writable by group or others
  (a shared ``VAIC_CACHE_DIR``, say), is not loaded (a warning says why; the JIT runs).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import importlib.machinery
import importlib.util
import os
import platform
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

from hoidata.user_cache import (
    module_file,
    package_file,
    prepare_folder,
    user_cache_dir,
    user_cache_unsafe,
)

#: Environment variable: "jit" runs every kernel under numba's JIT (no ahead-of-time
#: build); "aot" (the default) builds and loads the compiled modules.
MODE_ENV = "VAIC_KERNELS"
MODES = ("aot", "jit")
#: Why-the-JIT messages already warned about in this process.
_WARNED: set[str] = set()


def cache_root() -> Path:
    """The folder of the compiled kernel modules (`hoidata.user_cache`: kernels)."""
    return user_cache_dir("kernels")


def env_choice(name: str, choices: tuple[str, ...]) -> str:
    """Environment variable `name`, one of `choices` (case and spaces ignored; unset or
    empty: the first); a ConfigError names the valid values."""
    value = os.environ.get(name, choices[0]).strip().lower() or choices[0]
    if value not in choices:
        from hoidata.errors import ConfigError

        raise ConfigError(
            f"environment variable {name}={value!r}: expected one of {', '.join(choices)}"
        )
    return value


def kernel_mode() -> str:
    """$VAIC_KERNELS ("aot" by default); a ConfigError names the valid values."""
    return env_choice(MODE_ENV, MODES)


def cpu_identity() -> bytes:
    """The CPU the build is for (compiled for the host's instruction set): its model and
    feature flags on Linux, platform.processor() elsewhere."""
    try:
        with open("/proc/cpuinfo", "rb") as fh:
            lines = [ln for ln in fh.read().splitlines()
                     if ln.startswith((b"model name", b"flags", b"Features"))]  # fmt: skip
        return b"\n".join(sorted(set(lines)))
    except OSError:
        return platform.processor().encode()


class KernelSet:
    """The `@njit` kernels of module `module`, each for the signature given in
    `signatures` (name -> numba signature string), compiled ahead of time (module doc).
    Attribute access gives a kernel: `KERNELS.forward_kinematics(...)`."""

    def __init__(self, module: str, signatures: dict[str, str]):
        self.module = module
        self.signatures = dict(signatures)
        self._compiled = None  # the extension module, False where none is used
        self.status = "not loaded"
        """How the kernels run: 'compiled ahead of time', 'JIT (...why...)'."""
        self.jit_calls: dict[str, int] = {}
        """Calls of compiled kernels that ran under the JIT instead, by kernel: their
        arguments did not match the compiled signature."""

    # -- the build's identity and place -------------------------------------------------
    def _source(self, module: str) -> bytes:
        return module_file(module)

    def key(self) -> str:
        """Hash of what the build depends on (module doc), computed once per set."""
        if "_key" not in self.__dict__:
            self._key = self._hash()
        return self._key

    def _hash(self) -> str:
        h = hashlib.sha256()
        h.update(self.module.encode() + b"\0" + self._source(self.module) + b"\0")
        h.update(Path(__file__).read_bytes())
        h.update(repr(sorted(self.signatures.items())).encode())
        for package in ("numba", "llvmlite", "numpy"):  # numpy: the module's C API
            h.update(package_file(package, "_version.py") + package_file(package, "version.py"))
        # numba's settings from the environment (NUMBA_OPT, NUMBA_BOUNDSCHECK, ...)
        h.update(
            repr(sorted((k, v) for k, v in os.environ.items() if k.startswith("NUMBA_"))).encode()
        )
        h.update(sys.version.encode() + platform.machine().encode() + cpu_identity())
        return h.hexdigest()[:24]

    def path(self) -> Path:
        """Where this set's compiled module lives (or will)."""
        suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
        return cache_root() / f"{self._name()}{suffix}"

    def _name(self) -> str:
        return f"vaic_{self.module.replace('.', '_').strip('_')}_{self.key()}"

    # -- loading ------------------------------------------------------------------------
    def __getattr__(self, name: str) -> Callable:
        if name.startswith("_") or name not in self.__dict__.get("signatures", {}):
            raise AttributeError(
                f"{type(self).__name__} of {self.__dict__.get('module')!r} has no kernel "
                f"{name!r}; kernels: {', '.join(sorted(self.__dict__.get('signatures', {})))}"
            )
        if self._compiled is None:
            self._compiled = self._load()
        fn = self._kernel(name)
        setattr(self, name, fn)  # later lookups skip __getattr__
        return fn

    def _jit(self, name: str) -> Callable:
        return getattr(importlib.import_module(self.module), name)

    def _kernel(self, name: str) -> Callable:
        if self._compiled is False:
            return self._jit(name)
        compiled = getattr(self._compiled, name)
        matches = _argument_check(self.signatures[name])
        fallback: list[Callable] = []

        def kernel(*args):
            # The compiled module does not check its arguments (a strided or float32
            # array would be read as the signature's): a call that does not match the
            # signature exactly runs under the JIT.
            if matches(args):
                return compiled(*args)
            self.jit_calls[name] = self.jit_calls.get(name, 0) + 1
            if not fallback:
                fallback.append(self._jit(name))
            return fallback[0](*args)

        kernel.__name__ = kernel.__qualname__ = name
        kernel.__doc__ = getattr(compiled, "__doc__", None)
        return kernel

    def _load(self):
        """The compiled module (built first where there is none), or False (the JIT)."""
        if kernel_mode() == "jit":
            self.status = f"JIT ({MODE_ENV}=jit)"
            return False
        path = self.path()
        failed = path.with_name(path.name + ".failed")
        if not path.is_file():
            if failed.is_file():
                return self._jit_instead(
                    f"the build failed before (why: {failed}; delete it to try again)"
                )
            unwritable = prepare_folder(path.parent)
            if unwritable:  # nothing can be built or recorded there
                return self._jit_instead(f"the cache cannot be written: {unwritable}")
            try:
                self._build(path)
            except Exception as exc:  # no compiler, no pycc: the JIT
                reason = f"{type(exc).__name__}: {exc}".strip()
                with contextlib.suppress(OSError):
                    failed.write_text(reason + "\n")
                return self._jit_instead(
                    f"the build failed: {reason.splitlines()[0][:300]} (recorded in {failed}; "
                    f"delete it to try again)"
                )
        unsafe = user_cache_unsafe(path)
        if unsafe:  # a module someone else could have written: never load it
            return self._jit_instead(f"not loading {path}: {unsafe}")
        try:
            spec = importlib.util.spec_from_file_location(self._name(), path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        except (ImportError, OSError) as exc:
            return self._jit_instead(f"could not load {path}: {exc}")
        self.status = f"compiled ahead of time ({path})"
        return module

    def _jit_instead(self, why: str) -> bool:
        """Warn (once per process and reason) that the kernels run under the JIT; False."""
        self.status = f"JIT ({why})"
        if why not in _WARNED:
            _WARNED.add(why)
            warnings.warn(
                f"vaic: the kernels of {self.module} run under numba's JIT, not compiled "
                f"ahead of time: {why} (set {MODE_ENV}=jit to skip the attempt)",
                RuntimeWarning,
                stacklevel=4,
            )
        return False

    def _build(self, path: Path) -> None:
        """Compile the kernels with numba.pycc into `path` (through a temporary folder
        beside it, renamed into place: a concurrent build or an interrupted one leaves no
        half-written module)."""
        from numba.core import sigutils

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pycc's pending deprecation
            from numba.pycc import CC
        print(
            f"vaic: compiling the kernels of {self.module} ahead of time, once for this "
            f"environment (some seconds) into {path.parent}",
            file=sys.stderr,
            flush=True,
        )
        source = importlib.import_module(self.module)  # (`_load` prepared the folder)
        with tempfile.TemporaryDirectory(dir=path.parent, prefix=".build-") as tmp:
            cc = CC(self._name())
            cc.output_dir = tmp
            cc.target_cpu = "host"
            cc.verbose = False
            for name, signature in self.signatures.items():
                args, _ = sigutils.normalize_signature(signature)
                cc.export(name, signature)(_forwarder(getattr(source, name), len(args)))
            with _quiet():
                cc.compile()
            built = Path(tmp) / path.name
            if not built.is_file():
                raise FileNotFoundError(f"numba.pycc wrote no {built.name}")
            built.chmod(0o755)
            os.replace(built, path)


def _split_top(text: str) -> list[str]:
    """`text` split at the commas outside brackets and parentheses."""
    parts, depth, start = [], 0, 0
    for k, ch in enumerate(text):
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:k].strip())
            start = k + 1
    tail = text[start:].strip()
    return parts + ([tail] if tail else [])


def _argument_check(signature: str) -> Callable[[tuple], bool]:
    """A test of a call's arguments against a signature string of this module's form
    ("ret(float64[:, ::1], int64[::1], float64)"): each array argument a writeable,
    aligned ndarray of that dtype and number of dimensions, C-contiguous where the
    signature says ::1; each scalar a real number (an integer for int64)."""
    import numbers

    import numpy as np

    depth = 0
    for k in range(len(signature) - 1, -1, -1):  # the last parenthesized group: the args
        depth += {")": 1, "(": -1}.get(signature[k], 0)
        if depth == 0:
            break
    specs = []
    for arg in _split_top(signature[k + 1 : -1]):
        if "[" in arg:
            dtype, dims = arg.split("[", 1)
            dims = dims.rstrip("]").split(",")
            specs.append((np.dtype(dtype.strip()), len(dims), dims[-1].strip() == "::1"))
        else:
            specs.append((numbers.Integral if arg.startswith("int") else numbers.Real, None, None))

    ndarray, plain = np.ndarray, (float, int)

    def matches(args: tuple) -> bool:
        if len(args) != len(specs):
            return False
        for a, (kind, ndim, contiguous) in zip(args, specs, strict=True):
            if ndim is None:
                if type(a) in plain and (kind is numbers.Real or type(a) is int):
                    continue  # the common case, without the abstract-class checks
                if not isinstance(a, kind) or isinstance(a, (bool, np.bool_)):
                    return False
                continue
            if not (isinstance(a, ndarray) and a.dtype == kind and a.ndim == ndim):
                return False
            flags = a.flags  # behaved: aligned and writeable; carray: and C-contiguous
            if not (flags.carray if contiguous else flags.behaved):
                return False
        return True

    return matches


def _forwarder(kernel, nargs: int):
    """A Python function of `nargs` arguments that calls `kernel` with them: what pycc
    compiles and exports, so that the kernel itself is compiled with its own options."""
    names = ", ".join(f"a{k}" for k in range(nargs))
    namespace = {"kernel": kernel}
    exec(f"def forward({names}):\n    return kernel({names})\n", namespace)  # noqa: S102
    return namespace["forward"]


@contextlib.contextmanager
def _quiet():
    """Silence the C compiler's and distutils' output of a build (stdout, stderr), unless
    the build fails: then it is re-raised with the output's end in its message."""
    with tempfile.TemporaryFile(mode="w+b") as log:
        saved = [os.dup(1), os.dup(2)]
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield
        except Exception as exc:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            log.seek(0)
            tail = log.read()[-2000:].decode(errors="replace")
            raise RuntimeError(f"{exc}\n{tail}") from exc
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
