"""The raw EPA Test Car List of any model year (nodes.validation.rawlist, ``--list``).

Raw lists are written here in tmp_path in the shape EPA publishes them (one row per test,
the 2022 column names or other years' spellings): tolerant column matching, the missing
column error, the documented filter with its counts, the BEV unit conversion by hand, bad
numbers counted, the round trip of shipped rows through a raw list, and the CLI end to end.
"""
import csv
import json
from pathlib import Path
from xml.sax.saxutils import escape
import zipfile

import pytest

from nodes.cli.main import main
from nodes.validation import rawlist

ROOT = Path(__file__).resolve().parents[1]
GAS = ROOT / 'config' / 'validation' / 'epa_2022_gasoline_cars.csv'
BEV = ROOT / 'config' / 'validation' / 'epa_2022_bev.csv'
# the columns of the 2022 list the selection reads, in its order, and two it does not
HEADER = ['Model Year', 'Represented Test Veh Make', 'Represented Test Veh Model',
          'Test Vehicle ID', 'Test Veh Configuration #', 'Test Veh Displacement (L)',
          'Vehicle Type', 'Rated Horsepower', '# of Cylinders and Rotors', 'Engine Code',
          'Tested Transmission Type Code', '# of Gears', 'Transmission Lockup?',
          'Drive System Code', 'Equivalent Test Weight (lbs.)', 'Axle Ratio', 'N/V Ratio',
          'Analytically Derived FE?', 'Test Procedure Description',
          'Test Fuel Type Description', 'Test Category', 'RND_ADJ_FE', 'FE Bag 1', 'FE Bag 2',
          'FE Bag 3', 'DT-Inertia Work Ratio Rating', 'DT-Absolute Speed Change Ratg',
          'DT-Energy Economy Rating', 'Target Coef A (lbf)', 'Target Coef B (lbf/mph)',
          'Target Coef C (lbf/mph**2)', 'Averging Method Desc']
PROC = {'FTP': 'Federal fuel 2-day exhaust (w/can load)', 'HWY': 'HWFE',
        'CDU': 'Charge Depleting UDDS', 'CDH': 'Charge Depleting Highway', 'US06': 'US06'}


def _test(model, vid, kind, fe, bags=('', '', ''), make='MAKE', vtype='Car',
          fuel='Tier 2 Cert Gasoline', adfe='No', cyl='4', disp='2.0', etw='3500', year='2022',
          iwr='0.5', hp='150'):
    cat = {'CDU': 'CD', 'CDH': 'CD'}.get(kind, kind)
    return {'Model Year': year, 'Represented Test Veh Make': make,
            'Represented Test Veh Model': model, 'Test Vehicle ID': vid,
            'Test Veh Configuration #': '1', 'Test Veh Displacement (L)': disp,
            'Vehicle Type': vtype, 'Rated Horsepower': hp, '# of Cylinders and Rotors': cyl,
            'Engine Code': 'X', 'Tested Transmission Type Code': 'A', '# of Gears': '6',
            'Transmission Lockup?': 'Y', 'Drive System Code': 'F',
            'Equivalent Test Weight (lbs.)': etw, 'Axle Ratio': '3.5', 'N/V Ratio': '28',
            'Analytically Derived FE?': adfe, 'Test Procedure Description': PROC[kind],
            'Test Fuel Type Description': fuel, 'Test Category': cat, 'RND_ADJ_FE': str(fe),
            'FE Bag 1': bags[0], 'FE Bag 2': bags[1], 'FE Bag 3': bags[2],
            'DT-Inertia Work Ratio Rating': iwr, 'DT-Absolute Speed Change Ratg': '99.99',
            'DT-Energy Economy Rating': '0.1', 'Target Coef A (lbf)': '30',
            'Target Coef B (lbf/mph)': '0.2', 'Target Coef C (lbf/mph**2)': '0.02',
            'Averging Method Desc': 'No averaging'}


def _write(path, rows, header=HEADER, rename=None):
    rename = rename or {}
    with open(path, 'w', newline='', encoding='utf-8-sig') as fh:   # EPA's files: a BOM
        w = csv.writer(fh)
        w.writerow([rename.get(h, h) for h in header])
        for r in rows:
            w.writerow([r.get(h, '') for h in header])
    return path


def _write_xlsx(path, rows, header=HEADER, title=('EPA Test Car List', '')):
    """A minimal workbook as EPA's spreadsheets are: title lines, then the header, numbers."""
    lines = [list(title), list(header)] + [[r.get(h, '') for h in header] for r in rows]
    strings, sheet = [], []
    for i, line in enumerate(lines, 1):
        cells = []
        for j, v in enumerate(line):
            ref = (chr(65 + j // 26 - 1) if j >= 26 else '') + chr(65 + j % 26) + str(i)
            if v == '':
                continue
            try:
                float(v)
                cells.append(f'<c r="{ref}"><v>{float(v)!r}</v></c>')
            except ValueError:
                strings.append(v)
                cells.append(f'<c r="{ref}" t="s"><v>{len(strings) - 1}</v></c>')
        sheet.append(f'<row r="{i}">{"".join(cells)}</row>')
    m = 'http://schemas.openxmlformats.org/spreadsheetml/2006/main'
    r = 'http://schemas.openxmlformats.org/officeDocument/2006/relationships'
    with zipfile.ZipFile(path, 'w') as z:
        z.writestr('xl/workbook.xml', f'<workbook xmlns="{m}" xmlns:r="{r}"><sheets><sheet '
                   'name="A" sheetId="1" r:id="rId1"/></sheets></workbook>')
        z.writestr('xl/_rels/workbook.xml.rels', '<Relationships xmlns="http://schemas.'
                   'openxmlformats.org/package/2006/relationships"><Relationship Id="rId1" '
                   'Target="worksheets/data.xml"/></Relationships>')
        z.writestr('xl/sharedStrings.xml', f'<sst xmlns="{m}">' + ''.join(
            f'<si><t>{escape(x)}</t></si>' for x in strings) + '</sst>')
        z.writestr('xl/worksheets/data.xml', f'<worksheet xmlns="{m}"><sheetData>'
                   f'{"".join(sheet)}</sheetData></worksheet>')
    return path


BAGS = ('28', '30', '33')
MIXED = [
    _test('Sedan', 'A1', 'FTP', 30, BAGS, iwr='1.0'),
    _test('Sedan', 'A1', 'FTP', 30, ('28', '20', '33'), iwr='2.0'),   # repeated: harmonic
    _test('Sedan', 'A1', 'HWY', 45),
    _test('Sedan', 'A1', 'US06', 25),                                  # another test
    _test('Sedan Hybrid', 'B1', 'FTP', 50, ('45', '55', '52')),        # full hybrid by name
    _test('Sedan Hybrid', 'B1', 'HWY', 50),
    _test('Wagon PHEV', 'C1', 'FTP', 30, BAGS),                        # plug-in: has a CD test
    _test('Wagon PHEV', 'C1', 'HWY', 40),
    _test('Wagon PHEV', 'C1', 'CDU', 99),
    _test('EV', 'D1', 'CDU', 120, fuel='Electricity', cyl=''),         # BEV: not gasoline
    _test('EV', 'D1', 'CDH', 100, fuel='Electricity', cyl=''),
    _test('Coupe', 'E1', 'FTP', 30, BAGS, adfe='Yes'),                 # analytically derived
    _test('Coupe', 'E1', 'HWY', 40, adfe='Yes'),
    _test('Diesel', 'F1', 'FTP', 40, BAGS, fuel='Federal Cert Diesel 7-15 PPM Sulfur'),
    _test('Pickup', 'G1', 'FTP', 20, ('18', '20', '22'), vtype='Truck'),
    _test('Pickup', 'G1', 'HWY', 28, vtype='Truck'),
    _test('Bus', 'H1', 'HWY', 10, vtype='Medium Duty'),                # not a light vehicle
    _test('Roadster', 'J1', 'FTP', 30, ('28', '', '33')),              # a bag missing
    _test('Roadster', 'J1', 'HWY', 40),
    _test('Only city', 'K1', 'FTP', 30, BAGS),                         # no HWFE
    _test('Bad weight', 'L1', 'FTP', 30, BAGS, etw='n/a'),             # unusable numbers
    _test('Bad weight', 'L1', 'HWY', 40, etw='n/a'),
    _test('Sienna', 'M1', 'FTP', 22, BAGS, vtype='Truck'),             # hybrid-only in 2022
    _test('Sienna', 'M1', 'HWY', 28, vtype='Truck'),
    _test('Sienna', 'N1', 'FTP', 22, BAGS, vtype='Truck', year='2019'),  # conventional then
    _test('Sienna', 'N1', 'HWY', 28, vtype='Truck', year='2019'),
    _test('SUV MHEV', 'P1', 'FTP', 25, ('22', '24', '27'), vtype='Truck'),   # 48 V: kept
    _test('SUV MHEV', 'P1', 'HWY', 30, vtype='Truck'),
]


def test_column_names_matched_across_spellings():
    header = ['\ufeffmodel year', 'REPRESENTED TEST VEHICLE MAKE', 'Represented  Test Veh Model',
              'Test Vehicle ID ', 'Test Veh Configuration Number', 'Number of Gears',
              'Equivalent Test Weight (lbs)', 'DT-Absolute Speed Change Rating',
              'Target Coefficient C (lbf/mph^2)', 'ETW']
    names = rawlist.match_columns(header)
    assert names['Model Year'] == '\ufeffmodel year'
    assert names['Represented Test Veh Make'] == 'REPRESENTED TEST VEHICLE MAKE'
    assert names['Represented Test Veh Model'] == 'Represented  Test Veh Model'
    assert names['Test Vehicle ID'] == 'Test Vehicle ID '
    assert names['Test Veh Configuration #'] == 'Test Veh Configuration Number'
    assert names['# of Gears'] == 'Number of Gears'
    # the canonical spelling wins over an alias present too
    assert names['Equivalent Test Weight (lbs.)'] == 'Equivalent Test Weight (lbs)'
    assert names['DT-Absolute Speed Change Ratg'] == 'DT-Absolute Speed Change Rating'
    assert names['Target Coef C (lbf/mph**2)'] == 'Target Coefficient C (lbf/mph^2)'
    assert 'Axle Ratio' not in names
    assert rawlist.match_columns(['ETW'])['Equivalent Test Weight (lbs.)'] == 'ETW'


def test_another_years_spelling_reads_like_the_2022_one(tmp_path):
    rename = {'Represented Test Veh Make': 'Represented Test Vehicle Make',
              'Equivalent Test Weight (lbs.)': 'EQUIVALENT TEST WEIGHT (LBS)',
              '# of Gears': 'Number of Gears', 'Test Veh Configuration #': 'Configuration #'}
    a = rawlist.gasoline_subset(_write(tmp_path / 'a.csv', MIXED))
    b = rawlist.gasoline_subset(_write(tmp_path / 'b.csv', MIXED, rename=rename))
    assert a.rows == b.rows and a.dropped_tests == b.dropped_tests and len(a.rows) == 4
    # values drift like names: case and spacing of the codes, N for No
    drift = [dict(r, **{'Vehicle Type': r['Vehicle Type'].lower() + ' ',
                        'Test Fuel Type Description': r['Test Fuel Type Description'].upper(),
                        'Analytically Derived FE?': r['Analytically Derived FE?'][0],
                        'Test Category': r['Test Category'].lower(),
                        'Test Procedure Description': '  ' + r['Test Procedure Description']})
             for r in MIXED]
    d = rawlist.gasoline_subset(_write(tmp_path / 'd.csv', drift))
    assert [r['model'] for r in d.rows] == [r['model'] for r in a.rows]
    assert d.dropped_tests == a.dropped_tests
    assert [r['vehicle_type'] for r in d.rows] == ['Truck', 'Car', 'Truck', 'Truck']
    # an optional column absent (no drive-quality ratings before J2951): empty, not an error
    header = [h for h in HEADER if not h.startswith('DT-') and h != 'Model Year']
    c = rawlist.gasoline_subset(_write(tmp_path / 'c.csv', MIXED, header=header))
    assert [r['ftp_iwr_pct'] for r in c.rows] == ['', '', '']
    assert [r['model'] for r in c.rows] == ['Pickup', 'Sedan', 'SUV MHEV']   # no year: hybrid


def test_missing_column_is_one_line_exit_2(tmp_path, capsys):
    header = [h for h in HEADER if h != 'Equivalent Test Weight (lbs.)']
    path = _write(tmp_path / 'RAW.csv', MIXED, header=header)
    with pytest.raises(rawlist.ListError, match=r"no column 'Equivalent Test Weight"):
        rawlist.gasoline_subset(path)
    for cmd in ('epa', 'bev'):
        assert main(['validate', cmd, '--list', str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"vehicle-energy validate: error: {path}: no column "
                              "'Equivalent Test Weight (lbs.)' (or alias 'Equivalent Test "
                              "Weight', 'ETW (lbs.)', 'ETW'")
        assert '\n' not in err and 'Traceback' not in err
    empty = tmp_path / 'empty.csv'
    empty.write_text('')
    assert main(['validate', 'epa', '--list', str(empty)]) == 2
    assert 'empty file' in capsys.readouterr().err
    assert main(['validate', 'epa', '--list', str(tmp_path / 'none.csv')]) == 2
    assert 'no such file' in capsys.readouterr().err
    binary = tmp_path / 'binary.csv'
    binary.write_bytes(b'\x00\x81\x8d\x8f\x90\x9d' * 10)
    assert main(['validate', 'epa', '--list', str(binary)]) == 2
    assert capsys.readouterr().err.startswith('vehicle-energy validate: error: ')


def test_gasoline_filter_counts_and_averaging(tmp_path):
    sel = rawlist.gasoline_subset(_write(tmp_path / 'RAW.csv', MIXED))
    assert [r['model'] for r in sel.rows] == ['Pickup', 'Sedan', 'Sienna', 'SUV MHEV']
    assert sel.tests_read == len(MIXED)
    assert dict(sel.dropped_tests) == {
        'full hybrid (model name or engine)': 4,             # Sedan Hybrid, Sienna 2022
        'plug-in (its test vehicle has a charge-depleting test)': 3,
        'not on certification gasoline (Test Fuel Type Description)': 3,  # 2 BEV, diesel
        'analytically derived, not measured': 2,
        'not a car or light truck (Vehicle Type)': 1,
        'another test (not FTP or HWFE)': 1,                  # the US06
        'FTP without all three bag fuel economies': 1,
        'unusable number in Equivalent Test Weight (lbs.)': 2}
    # the roadster (HWFE only left) and the city-only coupe
    assert dict(sel.dropped_vehicles) == {'without both an FTP and an HWFE test': 2}
    sedan = sel.rows[1]
    assert float(sedan['ftp_bag2_mpg']) == pytest.approx(24.0)       # 2 / (1/30 + 1/20)
    assert float(sedan['ftp_bag1_mpg']) == 28.0 and float(sedan['hwfe_mpg']) == 45.0
    assert float(sedan['ftp_iwr_pct']) == pytest.approx(1.5)          # ratings: arithmetic
    assert sedan['ftp_ascr_pct'] == ''                                  # 99.99: not given
    assert [r['mild_hybrid'] for r in sel.rows] == ['N', 'N', 'N', 'Y']
    lines = sel.report_lines()
    assert lines[0] == f'{len(MIXED)} tests read, 4 vehicles selected'
    assert '  tests left out: 2 unusable number in Equivalent Test Weight (lbs.)' in lines


def test_bev_conversion_by_hand_and_bad_numbers(tmp_path):
    rows = [_test('EV', 'D1', 'CDU', 120, fuel='Electricity', cyl=''),
            _test('EV', 'D1', 'CDU', 150, fuel='Electricity', cyl=''),   # repeated
            _test('EV', 'D1', 'CDH', 100, fuel='Electricity', cyl=''),
            _test('EV kWh', 'D2', 'CDU', 25.0, fuel='Electricity', cyl=''),   # kWh/100 mi
            _test('EV kWh', 'D2', 'CDH', 28.5, fuel='Electricity', cyl=''),
            _test('EV odd', 'D3', 'CDU', 25.0, fuel='Electricity', cyl=''),
            _test('EV odd', 'D3', 'CDH', 50.0, fuel='Electricity', cyl=''),   # ratio 2: entry
            _test('EV bad', 'D4', 'CDU', 'abc', fuel='Electricity', cyl=''),
            _test('EV bad', 'D4', 'CDH', 100, fuel='Electricity', cyl='', hp='-'),
            _test('PHEV', 'D5', 'CDU', 90, fuel='Electricity', cyl='4'),
            _test('Sedan', 'A1', 'FTP', 30, BAGS)]
    sel = rawlist.bev_subset(_write(tmp_path / 'RAW.csv', rows))
    assert [r['model'] for r in sel.rows] == ['EV', 'EV kWh']
    ev, kwh = sel.rows
    # 33.705 kWh per gallon equivalent: 3370.5 / MPGe kWh/100 mi, averaged per distance
    assert float(ev['udds_kwh_per_100mi']) == pytest.approx((28.0875 + 22.47) / 2, abs=1e-4)
    assert float(ev['hwfet_kwh_per_100mi']) == pytest.approx(33.705, abs=1e-4)
    assert ev['source_unit'] == 'MPGe'
    assert (float(kwh['udds_kwh_per_100mi']), float(kwh['hwfet_kwh_per_100mi'])) == (25.0, 28.5)
    assert kwh['source_unit'] == 'kWh/100mi'
    assert sel.dropped_tests['unusable number in RND_ADJ_FE'] == 1
    assert sel.dropped_tests['unusable number in Rated Horsepower'] == 1
    assert sel.dropped_tests['plug-in hybrid (has cylinders)'] == 1
    assert sel.dropped_tests['not electricity (Test Fuel Type Description)'] == 1
    assert sum(sel.dropped_vehicles.values()) == 1 and sel.notes == [
        'dropped MAKE EV odd D3: highway/city energy ratio 2.00']
    assert rawlist.kwh_per_100mi('112.35') == (pytest.approx(30.0), 'MPGe')


def _as_raw_gasoline(row):
    bags = (row['ftp_bag1_mpg'], row['ftp_bag2_mpg'], row['ftp_bag3_mpg'])
    common = {src: row[name] for name, src in rawlist.KEEP}
    common.update({'Model Year': '2022', 'Test Fuel Type Description': 'Tier 2 Cert Gasoline',
                   'Analytically Derived FE?': 'No'})
    ftp = dict(common, **{'Test Category': 'FTP', 'Test Procedure Description': PROC['FTP'],
                          'RND_ADJ_FE': row['ftp_mpg'], 'FE Bag 1': bags[0],
                          'FE Bag 2': bags[1], 'FE Bag 3': bags[2]})
    hwy = dict(common, **{'Test Category': 'HWY', 'Test Procedure Description': 'HWFE',
                          'RND_ADJ_FE': row['hwfe_mpg']})
    for test, raw in (('ftp', ftp), ('hwfe', hwy)):
        for name, src in rawlist.DRIVE_QUALITY:
            raw[src] = row[f'{test}_{name}'] or '99.99'
    return [ftp, hwy]


def test_shipped_rows_round_trip_through_a_raw_list(tmp_path):
    shipped = GAS.read_text().splitlines()
    keep = shipped[:1] + shipped[1:40]        # a sorted slice: Acura ... with MHEV-free rows
    rows = list(csv.DictReader(keep))
    raw = [t for r in rows for t in _as_raw_gasoline(r)]
    sel = rawlist.gasoline_subset(_write(tmp_path / 'RAW.csv', raw))
    out = tmp_path / 'subset.csv'
    rawlist.write_subset(sel.rows, out, rawlist.GASOLINE_COLUMNS)
    assert out.read_text().splitlines() == keep
    bev_lines = BEV.read_text().splitlines()[:21]
    bev_rows = list(csv.DictReader(bev_lines))
    raw = []
    for r in bev_rows:
        base = {src: r[name] for name, src in rawlist.BEV_KEEP}
        base.update({'Test Fuel Type Description': 'Electricity', 'Test Category': 'CD',
                     'Analytically Derived FE?': 'No', '# of Cylinders and Rotors': ''})
        for kind, proc in (('udds', 'CDU'), ('hwfet', 'CDH')):
            kwh = float(r[f'{kind}_kwh_per_100mi'])
            fe = repr(3370.5 / kwh) if r['source_unit'] == 'MPGe' else r[f'{kind}_kwh_per_100mi']
            raw.append(dict(base, **{'Test Procedure Description': PROC[proc],
                                     'RND_ADJ_FE': fe}))
    sel = rawlist.bev_subset(_write(tmp_path / 'BEV.csv', raw))
    rawlist.write_subset(sel.rows, out, rawlist.BEV_COLUMNS)
    assert out.read_text().splitlines() == bev_lines


def test_cli_list_end_to_end(tmp_path, capsys):
    path = _write(tmp_path / 'RAW.csv', MIXED)
    assert main(['validate', 'epa', '--list', str(path), '--json', '--no-specs']) == 0
    s = json.loads(capsys.readouterr().out)
    assert s['n'] == 4 and s['representable'] == 4
    assert s['selection']['vehicles'] == 4 and s['selection']['tests_read'] == len(MIXED)
    assert s['selection']['dropped_tests']['full hybrid (model name or engine)'] == 4
    assert 'spec_table_joined' not in s
    # the spec table (2022 engine families) joins where its key fits: none of MAKE's
    plot = tmp_path / 'p.png'
    assert main(['validate', 'epa', '--list', str(path), '--worst', '2',
                 '--plot', str(plot)]) == 0
    out = capsys.readouterr().out
    assert f'{path}:\n{len(MIXED)} tests read, 4 vehicles selected' in out
    assert 'engine spec table (2022 engine families): 0 of 4 vehicles joined' in out
    assert '4/4 representable' in out and plot.stat().st_size > 1000
    ev = [_test('EV', 'D1', 'CDU', 120, fuel='Electricity', cyl='', hp='200', etw='4000'),
          _test('EV', 'D1', 'CDH', 100, fuel='Electricity', cyl='', hp='200', etw='4000')]
    bev_path = _write(tmp_path / 'BEV.csv', ev + MIXED[:3])
    assert main(['validate', 'bev', '--list', str(bev_path), '--json']) == 0
    s = json.loads(capsys.readouterr().out)
    assert s['n'] == 1 and s['representable'] == 1 and s['selection']['vehicles'] == 1
    meas = 3370.5 / 120
    assert 0.6 * meas < (1 + s['udds']['mean']) * meas < 1.5 * meas       # a real estimate
    # a list with nothing that passes the filter: one line, exit 2
    assert main(['validate', 'bev', '--list', str(path.with_name('x.csv'))]) == 2
    capsys.readouterr()
    nothing = _write(tmp_path / 'nothing.csv', MIXED[4:6])
    assert main(['validate', 'epa', '--list', str(nothing)]) == 2
    err = capsys.readouterr().err
    assert 'no gasoline car or light truck passes the filter (2 tests read; most left out ' \
        'as full hybrid (model name or engine): 2' in err


def test_cli_out_of_range_vehicles_named_not_a_traceback(tmp_path, capsys):
    rows = []
    for i, kw in enumerate(({'etw': '1e9'}, {'disp': '40'}, {})):
        rows += [_test(f'Car{i}', f'V{i}', 'FTP', 30, BAGS, **kw),
                 _test(f'Car{i}', f'V{i}', 'HWY', 40, **kw)]
    path = _write(tmp_path / 'RAW.csv', rows)
    assert main(['validate', 'epa', '--list', str(path), '--no-specs', '--json']) == 0
    s = json.loads(capsys.readouterr().out)
    assert (s['n'], s['representable']) == (3, 1)
    assert [x['name'] for x in s['not_representable']] == ['MAKE Car0', 'MAKE Car1']
    assert 'vehicle.mass_kg' in s['not_representable'][0]['error']
    assert main(['validate', 'epa', '--list', str(path), '--no-specs']) == 0
    out = capsys.readouterr().out
    assert '1/3 representable' in out and 'not representable: MAKE Car1: engine.displacement_l' \
        in out
    alone = _write(tmp_path / 'ONE.csv', rows[:2])
    assert main(['validate', 'epa', '--list', str(alone)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f'vehicle-energy validate: error: {alone}: none of the 1 vehicles '
                          'is representable (first: MAKE Car0: vehicle.mass_kg')


def test_spreadsheet_list_with_title_lines_reads_like_the_csv(tmp_path, capsys):
    csv_sel = rawlist.gasoline_subset(_write(tmp_path / 'RAW.csv', MIXED))
    xlsx = _write_xlsx(tmp_path / 'RAW.xlsx', MIXED)
    sel = rawlist.gasoline_subset(xlsx)
    assert sel.dropped_tests == csv_sel.dropped_tests
    assert [r['model'] for r in sel.rows] == [r['model'] for r in csv_sel.rows]
    for a, b in zip(sel.rows, csv_sel.rows):       # numbers as the sheet stores them
        assert {k: float(v) for k, v in a.items() if k.endswith('_mpg')} == \
            {k: float(v) for k, v in b.items() if k.endswith('_mpg')}
        assert a['etw_lb'] == b['etw_lb'] == '3500' and a['displacement_l'] == '2'
    # a CSV with title lines above its header reads the same
    titled = tmp_path / 'TITLED.csv'
    titled.write_text('Test Car List Data,,\nmodel year 2022,,\n'
                      + _write(tmp_path / 'x.csv', MIXED).read_text(encoding='utf-8-sig'))
    assert rawlist.gasoline_subset(titled).rows == csv_sel.rows
    broken = tmp_path / 'BROKEN.xlsx'
    broken.write_bytes(b'PK\x03\x04 not a zip')
    assert main(['validate', 'epa', '--list', str(broken)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f'vehicle-energy validate: error: {broken}: not a readable .xlsx')


def test_section_of_another_model_year(tmp_path, capsys):
    from nodes.validation import report
    rows = [dict(r, **{'Model Year': '2019'}) for r in MIXED]
    rows += [_test('EV', 'D9', kind, fe, fuel='Electricity', cyl='', hp='200', etw='4000',
                   year='2019') for kind, fe in (('CDU', 120), ('CDH', 100))]
    text, rec = report.list_sections(_write(tmp_path / '19tstcar.csv', rows))
    assert rec['year'] == '2019'
    assert text.startswith('## Model year 2019 (`19tstcar.csv`), not used in tuning')
    # the 2019 Sienna is conventional: 5 gasoline vehicles, 1 BEV (the MIXED EV's
    # UDDS/highway ratio 120/100 MPGe is a plausible one too)
    assert len(rec['gasoline']) == 5 and len(rec['bev']) == 2
    assert '| gasoline, 2019 list, with the engine spec table | 5 | 5 |' in text
    assert '| gasoline, 2019 list, its columns alone | 5 | 5 |' in text
    assert '| gasoline, 2019 list, with the spec table and the 2022 engine factors (measured ' \
        'tests; 0 vehicles joined) | 5 | 5 |' in text      # no 2022 engine family in it
    assert '| battery-electric, 2019 list | 2 | 2 |' in text
    assert 'joins 0 of 5 vehicles' in text
    assert '**Model year 2019, with the spec table: by transmission**' in text
    assert f'Gasoline: {len(rows)} tests read, 5 vehicles selected; tests left out: 5 not ' \
        'on certification gasoline (Test Fuel Type Description), 3 plug-in (its test ' \
        'vehicle has a charge-depleting test), 2 analytically derived' in text
    # a missing list stops `validate all` before the long run: one line, exit 2
    assert main(['validate', 'all', '--list', str(tmp_path / 'none.csv')]) == 2
    assert 'none.csv: no such file' in capsys.readouterr().err


# EPA's three documented layouts: the named one (the 2009 late release and every year since:
# the 2022 spelling above, the same in the 2010-2016 CSVs and the .xlsx of 2017 on), the
# coded field names of 2000-2009 and the short names of 1998-1999
CODED_HEADER = ['MDLYR_DT', 'VI_MFR_NM', 'VI_MFR_CD', 'CL_NM', 'OV_ID', 'VC_CNFG_NUM',
                'CLS_TYP_CD', 'GBE_CID_MSR', 'VC_RTD_HP_MSR', 'VC_CYL_CNT', 'TRNS', 'DRV_SYS_CD',
                'VC_DSN_ETW_MSR', 'VC_AXLE_RAT_MSR', 'VC_NV_RAT_MSR', 'TST_PRC_CD',
                'VEH_FL_TYP_CD', 'GT_RND_ADJ_QTY', 'TPF_DYN_TRK_A_MSR', 'TPF_DYN_TRK_B_MSR',
                'TPF_DYN_TRK_C_MSR', 'EF_ID']
CODED_ROW = ['2003', 'HONDA', '260', 'ACCORD', '3HNXV03.0FBP', '1', 'C', '183', '240', '6',
             'L5', 'F', '3625', '4.43', '34.6', '21', '61', '24.9', '35.1', '0.21', '0.019',
             '3HNXV03.0FBP']
SHORT_HEADER = ['yr', 'mfr name', 'carline', 'cid', 'rhp', 'trns', 'drv', 'etw', 'axle', 'n/v',
                'eng family']


def _lines(path, header, *rows):
    with open(path, 'w', newline='', encoding='cp1252') as fh:     # the older CSVs: cp1252
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def test_named_layout_of_older_years_reads_like_2022(tmp_path):
    """A 2010-2016 CSV: the 2022 names, cp1252 text, no J2951 ratings, extra columns."""
    header = ['Model Year', 'Vehicle Manufacturer Name', 'Veh Mfr Code'] + [
        h for h in HEADER if not h.startswith('DT-') and h != 'Model Year'] + [
        'FE_UNIT', 'FE Bag 4', 'Set Coef A (lbf)']
    rows = [dict(r, **{'Represented Test Veh Model': r['Represented Test Veh Model'] + ' Señor'})
            for r in MIXED if r['Model Year'] == '2022']
    path = tmp_path / '14tstcar.csv'
    with open(path, 'w', newline='', encoding='cp1252') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([r.get(h, '') for h in header])
    assert rawlist.layout(header) == 'named'
    sel = rawlist.gasoline_subset(path)
    assert sel.rows and all(r['model'].endswith('Señor') for r in sel.rows)
    assert all(r['ftp_iwr_pct'] == '' for r in sel.rows)
    ref = rawlist.gasoline_subset(_write(tmp_path / 'ref.csv', rows))
    assert [r['test_vehicle_id'] for r in sel.rows] == [r['test_vehicle_id'] for r in ref.rows]


def test_coded_layout_names_map_and_the_list_stops_with_one_line(tmp_path, capsys):
    names = rawlist.match_columns(CODED_HEADER)
    assert names['Equivalent Test Weight (lbs.)'] == 'VC_DSN_ETW_MSR'
    assert names['Target Coef C (lbf/mph**2)'] == 'TPF_DYN_TRK_C_MSR'
    assert names['RND_ADJ_FE'] == 'GT_RND_ADJ_QTY'
    assert names['Represented Test Veh Model'] == 'CL_NM'
    assert 'Test Veh Displacement (L)' not in names          # cubic inches: not the same field
    assert rawlist.layout(CODED_HEADER) == 'coded'
    path = _lines(tmp_path / '03tstcar.csv', CODED_HEADER, CODED_ROW)
    with pytest.raises(rawlist.ListError, match=r'coded layout of the model-2000-2009 lists') as e:
        rawlist.gasoline_subset(path)
    assert "'Represented Test Veh Make'" in str(e.value) and 'GBE_CID_MSR' in str(e.value)
    for cmd in ('epa', 'bev'):
        assert main(['validate', cmd, '--list', str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f'vehicle-energy validate: error: {path}: the coded layout')
        assert '\n' not in err and 'named layout (model year 2009 late release' in err


def test_short_layout_stops_with_one_line(tmp_path, capsys):
    assert rawlist.layout(SHORT_HEADER) == 'short'
    names = rawlist.match_columns(SHORT_HEADER)
    assert names['Equivalent Test Weight (lbs.)'] == 'etw' and names['N/V Ratio'] == 'n/v'
    path = _lines(tmp_path / '98tstcar.csv', SHORT_HEADER,
                  ['1998', 'HONDA', 'ACCORD', '183', '200', 'L4', 'F', '3500', '4.43', '30.1',
                   'WHNXV03.0FBP'])
    with pytest.raises(rawlist.ListError, match='short layout of the model-1998-1999 lists'):
        rawlist.gasoline_subset(path)
    assert main(['validate', 'epa', '--list', str(path)]) == 2
    assert 'no coast-down targets' in capsys.readouterr().err
    # a named list missing one column still names that column (not a layout)
    header = [h for h in HEADER if h != 'Axle Ratio']
    with pytest.raises(rawlist.ListError, match=r"no column 'Axle Ratio'"):
        rawlist.gasoline_subset(_write(tmp_path / 'named.csv', MIXED, header=header))
