"""The documentation of the public API: every docstring example runs and gives the
numbers it shows, every module declares ``__all__``, and every public name has a
docstring (with an Examples section for the names exported by ``femsand``)."""

import doctest
import importlib
import inspect
import pkgutil

import pytest

import femsand as fs

MODULES = ["femsand"] + sorted(m.name for m in pkgutil.walk_packages(fs.__path__, "femsand."))


OPTIONS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    """The ``>>>`` examples of every docstring of the module run and print what they
    show (this is how ``pytest`` runs the examples of the reference documentation)."""
    module = importlib.import_module(name)
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    failures = []
    for test in doctest.DocTestFinder().find(module, name):
        report: list[str] = []
        if runner.run(test, out=report.append).failed:
            failures.append(f"{test.name}:\n{''.join(report)}")
    assert not failures, "failing docstring examples in " + "\n".join(failures)


def test_every_module_declares_all():
    """Every module has ``__all__`` and every name in it exists."""
    missing, dangling = [], []
    for name in MODULES:
        module = importlib.import_module(name)
        if not hasattr(module, "__all__"):
            missing.append(name)
            continue
        dangling += [f"{name}.{n}" for n in module.__all__ if not hasattr(module, n)]
    assert not missing, f"modules without __all__: {missing}"
    assert not dangling, f"names in __all__ that do not exist: {dangling}"


def _exported():
    """(name, object) of the classes and functions of ``femsand.__all__`` and of the
    modules it exports (``femsand.analytic``, ``femsand.diagnostics``)."""
    out = []
    for name in fs.__all__:
        if name.startswith("__"):
            continue
        obj = getattr(fs, name)
        if inspect.ismodule(obj):
            out += [(f"{name}.{n}", getattr(obj, n)) for n in obj.__all__]
        else:
            out.append((name, obj))
    return [(n, o) for n, o in out if inspect.isclass(o) or inspect.isfunction(o)]


def test_exported_names_have_examples():
    """Every exported class and function has a docstring with an Examples section."""
    names = _exported()
    assert len(names) > 30
    no_doc = [n for n, obj in names if not inspect.getdoc(obj)]
    no_examples = [n for n, obj in names if "Examples\n--------" not in (inspect.getdoc(obj) or "")]
    assert not no_doc, f"no docstring: {no_doc}"
    assert not no_examples, f"no Examples section: {no_examples}"


def _builtin_member(cls, member: str) -> bool:
    """``member`` comes from a built-in base (``Exception.args``, ``OSError.errno``)."""
    return any(member in vars(base) for base in cls.__mro__ if base.__module__ == "builtins")


def test_public_methods_have_docstrings():
    """Every public method and property of the exported classes has a docstring of its
    own or inherited from a femsand base class (never only ``object``'s)."""
    undocumented = []
    for name, cls in _exported():
        if not inspect.isclass(cls):
            continue
        for member, value in inspect.getmembers(cls):
            if member.startswith("_") or _builtin_member(cls, member):
                continue
            if callable(value) or isinstance(value, property):
                doc = inspect.getdoc(value)
                if not doc or doc == inspect.getdoc(getattr(object, member, None)):
                    undocumented.append(f"{name}.{member}")
    assert not undocumented, f"undocumented methods / properties: {undocumented}"
