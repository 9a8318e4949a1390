import math

import pytest

from plant_fmu.params import (
    PARAMETER_INFO,
    CylinderParams,
    FrictionParams,
    InitialState,
    ParameterError,
    PlantParams,
    SupplyParams,
    ValveParams,
)


def test_table1_defaults_and_vector_roundtrip():
    p = PlantParams()
    flat = p.flat()
    assert flat["mass"] == 2.14 and flat["p_supply"] == 6.0e5 and flat["c_choked"] == 2.65e-8
    assert flat["f_static_pos"] == 54.0 and flat["v_stribeck_neg"] == 0.36
    assert set(flat) == set(PARAMETER_INFO)
    assert PlantParams.from_flat(flat) == p


@pytest.mark.parametrize("make, field, value", [
    (lambda: PlantParams(mass=0.0), "mass", "0.0"),
    (lambda: PlantParams(mass=-1.0), "mass", "-1.0"),
    (lambda: CylinderParams(stroke=0.0), "stroke", "0.0"),
    (lambda: CylinderParams(area_a=-4.9e-4), "area_a", "-0.00049"),
    (lambda: ValveParams(c_fill=-1e-6), "c_fill", "-1e-06"),
    (lambda: ValveParams(critical_ratio=1.2), "critical_ratio", "1.2"),
    (lambda: FrictionParams(c_viscous_neg=-3.0), "c_viscous_neg", "-3.0"),
    (lambda: FrictionParams(v_stribeck_pos=math.nan), "v_stribeck_pos", "nan"),
    (lambda: SupplyParams(p_supply=0.9e5), "p_supply", "90000.0"),
])
def test_invalid_values_name_field_and_value(make, field, value):
    with pytest.raises(ParameterError) as err:
        make()
    assert field in str(err.value) and value in str(err.value)


def test_unknown_name_and_initial_state_outside_stroke():
    with pytest.raises(ParameterError, match="unknown plant parameter.*'masss'"):
        PlantParams.from_flat({"masss": 2.0})
    with pytest.raises(ParameterError, match=r"y0 = 0\.7.*\[0, 0\.6\]"):
        InitialState(y0=0.7).check(PlantParams())
    with pytest.raises(ParameterError, match="pa0"):
        InitialState(pa0=-1.0).check(PlantParams())
