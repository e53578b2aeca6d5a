"""The solvers' options are declared once (umbrella.solve.options): the solvers take exactly
those names with those defaults, and the config schema's relax section is made from them."""

import dataclasses
import inspect

import numpy as np
import pytest

from umbrella.solve import options as O
from umbrella.solve.solvers import NewtonSettings, options_of, relax, relax_newton, relax_overdamped
from umbrella.study import config as C


def _tiny_model():
    from umbrella.model.energy import Model, Springs

    x0 = np.array([[0.0, 0, 0], [1.5, 0, 0], [0, 1.2, 0]])
    return Model(terms=[Springs.create([0, 1, 0], [1, 2, 2], [1.0, 1.0, 1.0], 1.0, 3)], n=3), x0


@pytest.mark.parametrize("fn,spec", [(relax_newton, O.NEWTON), (relax_overdamped, O.OVERDAMPED)])
def test_signature_shows_every_option_with_its_declared_default(fn, spec):
    params = inspect.signature(fn).parameters
    for o in spec:
        assert params[o.name].default == o.default or (o.default is None and params[o.name].default is None)
        assert params[o.name].kind is inspect.Parameter.KEYWORD_ONLY


def test_an_undeclared_option_is_a_type_error_naming_it():
    model, x0 = _tiny_model()
    with pytest.raises(TypeError, match=r"newton: unknown option\(s\) 'growth'"):
        relax_newton(model, x0, growth=2.0)
    with pytest.raises(TypeError, match=r"overdamped: unknown option\(s\) 'force_tol'"):
        relax_overdamped(model, x0, force_tol=1e-3)
    with pytest.raises(ValueError, match="unknown solver option"):
        relax(model, x0, "newton", growth=2.0)


def test_every_newton_option_reaches_the_iteration():
    """Each Newton option but the two relax_newton reads itself is a NewtonSettings field
    (none is accepted and then ignored), and each field is an option (path_tol: path_rtol in
    length units)."""
    fields = {f.name for f in dataclasses.fields(NewtonSettings)}
    names = {o.name for o in O.NEWTON}
    assert names - {"path_rtol", "linear_solver"} == fields - {"path_tol"}


def test_declared_defaults_are_what_a_relaxation_uses():
    """A relaxation with no options and one with every declared default spelled out take the
    same steps to the same state (the defaults are the declared ones, not another copy)."""
    model, x0 = _tiny_model()
    a = relax_newton(model, x0)
    b = relax_newton(model, x0, **{o.name: o.default for o in O.NEWTON})
    assert a.nit == b.nit and np.array_equal(a.x, b.x) and a.success
    c = relax_overdamped(model, x0, max_steps=50)
    d = relax_overdamped(model, x0, **{**{o.name: o.default for o in O.OVERDAMPED}, "max_steps": 50})
    assert np.array_equal(c.x, d.x)


def test_schema_relax_section_is_the_config_options():
    props = C.schema()["properties"]["relax"]["properties"]
    assert set(props) == {"solver"} | {o.name for spec in O.SPECS.values() for o in spec if o.config}
    assert set(props) - {"solver"} <= set(options_of("newton")) | set(options_of("overdamped"))
    cfg = C.load("config/test.yaml")
    for spec in O.SPECS.values():
        for o in spec:
            if o.config:
                assert cfg["relax"][o.name] == o.default   # the schema's default is the declared one


@pytest.mark.parametrize("key,bad", [("max_iter", 0), ("force_tol", 0.0), ("linear_solver", "lu"),
                                     ("dt", -0.1), ("path_rtol", "big")])
def test_config_value_out_of_the_declared_range_is_refused_naming_the_key(tmp_path, key, bad):
    import yaml

    cfg = yaml.safe_load(open("config/test.yaml"))
    cfg.setdefault("relax", {})[key] = bad
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(Exception, match=rf"relax.*{key}|{key}.*relax"):
        C.load(path)
