"""BEV spec-sheet inputs: wall energy, machine-type table, the spec-sheet BEV config.

Wall energy with the charging standby load (C2) by hand; the machine-type table of the EPA
list (config validity, lookup); the shipped spec-sheet BEV config with its machine type.
"""
import math

import pytest

from energy_models import validate_config
from energy_models.battery import wall_energy_j
from energy_models.params import ConfigError
from nodes.common.config import load_config, share_dir
from nodes.validation import bev


def test_wall_energy_standby_load_over_the_charging_time_by_hand():
    # R = 0: 9 MJ back at 7.2 kW DC takes 1250 s; 250 W standby for that time = 0.3125 MJ
    e = wall_energy_j(9e6, 400.0, 0.0, 0.9, 7200.0, 250.0)
    assert e == pytest.approx(9e6 / 0.9 + 250.0 * 9e6 / 7200.0, rel=1e-12)
    # lower charging power, longer charge, lower wall-to-battery efficiency (level 1 vs 2)
    slow = wall_energy_j(9e6, 400.0, 0.05, 0.9, 1400.0, 250.0)
    fast = wall_energy_j(9e6, 400.0, 0.05, 0.9, 11000.0, 250.0)
    assert 9e6 / slow < 9e6 / fast < 0.9
    # with the battery resistance: t_ch = E_b / (η_b P_ch), η_b from (C1)
    i = (-400.0 + math.sqrt(400.0 ** 2 + 4 * 0.1 * 7200.0)) / (2 * 0.1)
    eta_b = 400.0 * i / 7200.0
    e = wall_energy_j(9e6, 400.0, 0.1, 0.9, 7200.0, 250.0)
    assert e == pytest.approx(9e6 / (eta_b * 0.9) + 250.0 * 9e6 / (eta_b * 7200.0), rel=1e-12)
    assert wall_energy_j(-1e6, 400.0, 0.1, 0.9, 7200.0, 250.0) == 0.0


def test_machine_type_table_is_valid_and_covers_the_list():
    table = bev.machine_table()
    kinds = {'pm', 'induction', 'eesm'}
    for e in table:
        assert e['machine_type'] in kinds
        assert e['secondary_machine_type'] in kinds | {'same'}
        assert e['inverter'] in ('igbt', 'sic') and e['secondary_disconnect'] in ('Y', 'N')
        assert e['drive'] in ('', 'A', 'R', 'F') and len(e['source']) > 20
    rows = bev.load_rows()
    unknown = {r['make'] + ' ' + r['model'] for r in rows if not bev.machine_spec(r)}
    # the entries left out on purpose (not confidently published): the generic PM default
    assert all(u.startswith(('Rivian', 'Tesla Model S', 'Tesla Model X')) for u in unknown)
    assert {bev.machine_label(r) for r in rows} >= {'pm', 'induction', 'eesm',
                                                    'pm + induction, sic', 'pm + induction'}
    awd = next(r for r in rows if r['model'] == 'Model 3 Long Range AWD')
    v = bev.vehicle_values(awd)
    assert (v['motor.machine_type'], v['motor.secondary_machine_type'],
            v['motor.inverter']) == ('pm', 'induction', 'sic')
    cfg = validate_config(v)
    assert len(cfg['motor.partial_k']) == 7
    assert cfg['motor.partial_torque_fraction'] == bev.BevConstants().primary_share
    e_gmp = next(r for r in rows if r['model'] == 'Ioniq 5' and r['drive'] == 'A')
    assert bev.vehicle_values(e_gmp)['motor.machines_turning'] == 1       # disconnector


def test_machine_table_lookup_on_a_third_party_table(tmp_path):
    path = tmp_path / 'types.csv'
    path.write_text('make,model_pattern,drive,machine_type,secondary_machine_type,inverter,'
                    'secondary_disconnect,source\n'
                    'ACME,^rocket,A,pm,induction,sic,N,x\n'
                    ',rocket,,eesm,same,igbt,N,y\n')
    table = bev.machine_table(path)
    row = {'make': 'Acme', 'model': 'Rocket AWD', 'drive': 'A'}
    assert bev.machine_spec(row, table)['machine_type'] == 'pm'
    assert bev.machine_spec(dict(row, drive='R'), table)['machine_type'] == 'eesm'
    assert bev.machine_spec(dict(row, model='Other'), table) == {}


def test_spec_sheet_bev_config_with_machine_type():
    cfg = load_config(share_dir() / 'config' / 'generic_bev_spec.yaml')
    assert cfg['motor.machine_type'] == 'pm' and cfg['motor.partial_k'] == []
    with pytest.raises(ConfigError, match='secondary_machine_type'):
        validate_config(dict(cfg.values, **{'motor.secondary_machine_type': 'dc'}))
