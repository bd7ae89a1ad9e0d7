"""The raw EPA Test Car List of any model year: read, select and average it.

EPA publishes one Test Car List per model year (CSV or a spreadsheet, one row per test).
This module reads one (:func:`read`: CSV or .xlsx, title lines above the header skipped),
matching its column names tolerantly (case, spacing and punctuation,
``Vehicle``/``Veh``, ``Rating``/``Ratg``, ``#``/``Number`` and the aliases of
:data:`COLUMNS`), and reduces it to the subsets the validation runs on. EPA's files come in
three layouts (:data:`LAYOUTS`): the named one of the 2009 late release and later years is
read; a list in the coded (2000-2009) or short (1998-1999) layout stops with one line
saying which layout it is and what it lacks (:func:`layout`).

- :func:`select_gasoline`: gasoline cars and light trucks, one row per test vehicle and
  configuration with an FTP (all three bags) and an HWFE test, repeated tests averaged
  harmonically (fuel per distance), plug-ins and full hybrids removed, 48 V mild hybrids
  flagged, the SAE J2951 drive-quality ratings of the tests averaged;
- :func:`select_hybrid`: the full hybrids the gasoline filter removes, plug-ins left out,
  with the same grouping and averaging (their FTP and HWFE are charge-sustaining);
- :func:`select_bev`: battery-electric vehicles with both charge-depleting tests, the result
  converted to energy from the wall in kWh/100 mi (3370.5 / MPGe, or kWh/100 mi as listed),
  rows with an implausible highway/city ratio dropped as entry errors.

Every test row left out is counted by its reason (:class:`Selection`), rows with unusable
numbers among them; a missing required column raises :class:`ListError` naming it and its
aliases. ``bench/make_epa_subset.py`` writes the shipped 2022 subsets with these functions
(:func:`write_subset`); ``vehicle-energy validate epa|bev --list RAW.csv`` runs the
validation on any year's list through them.
"""
import collections
import csv
import dataclasses
import io
import math
from pathlib import Path
import re
from xml.etree import ElementTree
import zipfile

from nodes.common.config import share_dir

VALIDATION_DIR = share_dir() / 'config' / 'validation'
GASOLINE_OUT = VALIDATION_DIR / 'epa_2022_gasoline_cars.csv'
BEV_OUT = VALIDATION_DIR / 'epa_2022_bev.csv'
HEV_OUT = VALIDATION_DIR / 'epa_2022_hev.csv'

# EPA's files come in three layouts (the data-file instructions EPA publishes with the lists,
# and the readers of the whole series): LAYOUTS below. The named layout (the 2009 late
# release and every year since, CSV to 2016, .xlsx from 2017) writes the columns as the 2022
# list does; the coded layout (2000-2009) uses the database's field names, of which those
# in CODED map one to one; the short layout (1998-1999) has a dozen short names.
# canonical column (as the 2022 list writes it) -> other names: the coded and short layouts'
# names of the same field, then spellings tolerated (not documented, harmless: compared after
# the normalisation of column_key)
CODED = {'Model Year': 'MDLYR_DT', 'Represented Test Veh Model': 'CL_NM',
         'Test Vehicle ID': 'OV_ID', 'Test Veh Configuration #': 'VC_CNFG_NUM',
         'Vehicle Type': 'CLS_TYP_CD', 'Rated Horsepower': 'VC_RTD_HP_MSR',
         '# of Cylinders and Rotors': 'VC_CYL_CNT', 'Drive System Code': 'DRV_SYS_CD',
         'Equivalent Test Weight (lbs.)': 'VC_DSN_ETW_MSR', 'Axle Ratio': 'VC_AXLE_RAT_MSR',
         'N/V Ratio': 'VC_NV_RAT_MSR', 'RND_ADJ_FE': 'GT_RND_ADJ_QTY',
         'Target Coef A (lbf)': 'TPF_DYN_TRK_A_MSR',
         'Target Coef B (lbf/mph)': 'TPF_DYN_TRK_B_MSR',
         'Target Coef C (lbf/mph**2)': 'TPF_DYN_TRK_C_MSR'}
SHORT = {'Model Year': 'yr', 'Represented Test Veh Model': 'carline',
         'Rated Horsepower': 'rhp', 'Equivalent Test Weight (lbs.)': 'etw', 'Axle Ratio': 'axle',
         'N/V Ratio': 'n/v', 'Drive System Code': 'drv'}
# layout -> (model years, names that identify it, what it writes differently)
LAYOUTS = {
    'coded': ('2000-2009', ('MDLYR_DT', 'CL_NM', 'VC_RTD_HP_MSR', 'GBE_CID_MSR', 'TRNS'),
              'the manufacturer (VI_MFR_NM) but no make, the displacement in cubic inches '
              '(GBE_CID_MSR), gears and lock-up in one code (TRNS, e.g. L5), the test '
              'procedure and fuel as codes (TST_PRC_CD, VEH_FL_TYP_CD), no per-bag FTP fuel '
              'economy'),
    'short': ('1998-1999', ('yr', 'mfr name', 'carline', 'cid', 'rhp', 'trns', 'eng family'),
              'one row per vehicle, no coast-down targets and no test results by bag'),
}
COLUMNS = {
    'Model Year': ('MY', 'Model Yr'),
    'Represented Test Veh Make': ('Make', 'Represented Make'),
    'Represented Test Veh Model': ('Model', 'Represented Model'),
    'Test Vehicle ID': ('Test Veh ID', 'Vehicle ID'),
    'Test Veh Configuration #': ('Configuration #', 'Test Veh Config #', 'Configuration'),
    'Test Veh Displacement (L)': ('Displacement (L)', 'Engine Displacement (L)',
                                  'Displacement'),
    'Vehicle Type': ('Veh Type', 'Car/Truck'),
    'Rated Horsepower': ('Rated HP', 'Horsepower'),
    '# of Cylinders and Rotors': ('# of Cylinders', 'Cylinders', 'No of Cylinders'),
    'Tested Transmission Type Code': ('Transmission Type Code', 'Trans Type Code'),
    '# of Gears': ('Gears', 'No of Gears'),
    'Transmission Lockup?': ('Transmission Lockup', 'Lockup'),
    'Drive System Code': ('Drive Code', 'Drive System Cd'),
    'Equivalent Test Weight (lbs.)': ('Equivalent Test Weight', 'ETW (lbs.)', 'ETW',
                                      'Equiv. Test Weight (lbs.)', 'Test Weight (lbs.)'),
    'Axle Ratio': ('Axle',),
    'N/V Ratio': ('NV Ratio', 'N/V'),
    'Analytically Derived FE?': ('Analytically Derived FE', 'ADFE', 'Analytically Derived'),
    'Test Procedure Description': ('Test Procedure Desc', 'Test Procedure'),
    'Test Fuel Type Description': ('Test Fuel Type Desc', 'Test Fuel Type', 'Fuel Type'),
    'Test Category': ('Test Cat', 'Category'),
    'RND_ADJ_FE': ('RND ADJ FE', 'Rounded Adjusted FE', 'Adjusted FE', 'FE'),
    'FE Bag 1': ('Bag 1 FE', 'FE Bag1'),
    'FE Bag 2': ('Bag 2 FE', 'FE Bag2'),
    'FE Bag 3': ('Bag 3 FE', 'FE Bag3'),
    'DT-Inertia Work Ratio Rating': ('DT Inertia Work Ratio', 'Inertia Work Ratio Rating'),
    'DT-Absolute Speed Change Ratg': ('DT Absolute Speed Change Ratio Rating',
                                      'Absolute Speed Change Rating'),
    'DT-Energy Economy Rating': ('DT Energy Economy Ratg', 'Energy Economy Rating'),
    'Target Coef A (lbf)': ('Target Coef A', 'Target A (lbf)', 'Target Coefficient A (lbf)'),
    'Target Coef B (lbf/mph)': ('Target Coef B', 'Target B (lbf/mph)',
                                'Target Coefficient B (lbf/mph)'),
    'Target Coef C (lbf/mph**2)': ('Target Coef C', 'Target C (lbf/mph**2)',
                                   'Target Coef C (lbf/mph^2)', 'Target Coef C (lbf/mph2)',
                                   'Target Coefficient C (lbf/mph**2)'),
    'Test Number': ('Test No', 'Test #'),
}
# 'Test Number' tells a repeated test from the same test listed twice (the 2022 list has
# 25 such rows, e.g. a police and a civilian version): the test-retest scatter
# (nodes.validation.floor) counts distinct test numbers only
OPTIONAL = ('Model Year', 'DT-Inertia Work Ratio Rating', 'DT-Absolute Speed Change Ratg',
            'DT-Energy Economy Rating', 'Test Number')

HYBRID_NAMES = re.compile(r'hybrid|prius|insight|ioniq|niro|plug|phev|\d{3}h\b|recharge|'
                          r'energi|\d{3}e\b|prime|(?<!m)hev|\bt8\b|nsx|revero|sienna|venza', re.I)
# hybrid-only from model year 2021 on (the names are conventional vehicles before)
HYBRID_ONLY_FROM = {'sienna': 2021, 'venza': 2021}
# hybrid-only 2022 lines the model name does not tell: Toyota Sienna and Venza (above) and
# the Honda CR-V with the 2.0 L engine (the conventional CR-V has the 1.5 L turbo)
HYBRID_ENGINES = (('HONDA', 'CR-V', 2.0),)      # make, model start, displacement [L]
VEHICLE_TYPES = ('Car', 'Truck', 'Both')     # the list's classes: cars and light trucks
GASOLINE_FUELS = ('Tier 2 Cert Gasoline',)
MEASURED = ('No', 'N')                       # Analytically Derived FE?: measured
FTP_PROCEDURES = ('Federal fuel 2-day exhaust (w/can load)', 'Federal fuel 3-day exhaust')
KEEP = [  # output column <- source column
    ('make', 'Represented Test Veh Make'),
    ('model', 'Represented Test Veh Model'),
    ('test_vehicle_id', 'Test Vehicle ID'),
    ('configuration', 'Test Veh Configuration #'),
    ('displacement_l', 'Test Veh Displacement (L)'),
    ('rated_hp', 'Rated Horsepower'),
    ('cylinders', '# of Cylinders and Rotors'),
    ('vehicle_type', 'Vehicle Type'),
    ('transmission_code', 'Tested Transmission Type Code'),
    ('gears', '# of Gears'),
    ('lockup', 'Transmission Lockup?'),
    ('drive', 'Drive System Code'),
    ('etw_lb', 'Equivalent Test Weight (lbs.)'),
    ('axle_ratio', 'Axle Ratio'),
    ('nv_ratio', 'N/V Ratio'),
    ('target_a_lbf', 'Target Coef A (lbf)'),
    ('target_b_lbf_per_mph', 'Target Coef B (lbf/mph)'),
    ('target_c_lbf_per_mph2', 'Target Coef C (lbf/mph**2)'),
]
FE_COLUMNS = ['ftp_mpg', 'ftp_bag1_mpg', 'ftp_bag2_mpg', 'ftp_bag3_mpg', 'hwfe_mpg']
KWH_PER_GALLON_E = 33.705
KWH_PER_100MI_BELOW = 60.0      # MPGe of BEVs are > 60; kWh/100 mi values are < 60
BEV_RATIO_RANGE = (0.7, 1.45)   # highway / city energy per distance of real BEVs
BEV_KEEP = [('make', 'Represented Test Veh Make'), ('model', 'Represented Test Veh Model'),
            ('test_vehicle_id', 'Test Vehicle ID'), ('configuration', 'Test Veh Configuration #'),
            ('vehicle_type', 'Vehicle Type'), ('rated_hp', 'Rated Horsepower'),
            ('transmission_code', 'Tested Transmission Type Code'), ('gears', '# of Gears'),
            ('drive', 'Drive System Code'), ('etw_lb', 'Equivalent Test Weight (lbs.)'),
            ('axle_ratio', 'Axle Ratio'), ('nv_ratio', 'N/V Ratio')] + KEEP[-3:]
BEV_FE_COLUMNS = ['udds_kwh_per_100mi', 'hwfet_kwh_per_100mi', 'source_unit']
BEV_PROCEDURES = {'Charge Depleting UDDS': 'udds', 'Charge Depleting Highway': 'hwfet'}
# SAE J2951 drive-quality ratings of the trace actually driven, % (test against target):
# inertia work ratio, absolute speed change ratio, energy economy rating; per test, averaged
# per group like the fuel economy; 99.99 (and any |value| >= DRIVE_NOT_GIVEN) = not given
DRIVE_QUALITY = [('iwr_pct', 'DT-Inertia Work Ratio Rating'),
                 ('ascr_pct', 'DT-Absolute Speed Change Ratg'),
                 ('eer_pct', 'DT-Energy Economy Rating')]
DRIVE_COLUMNS = [f'{test}_{name}' for test in ('ftp', 'hwfe') for name, _ in DRIVE_QUALITY]
DRIVE_NOT_GIVEN = 99.0
# 48 V mild hybrids (belt starter-generator: stop-start, small recuperation) as the list
# names them; kept as engine vehicles, flagged in the output column ``mild_hybrid``
MILD_HYBRID_NAMES = re.compile(r'mhev|etorque|eq ?boost|mild', re.I)
GASOLINE_COLUMNS = [k for k, _ in KEEP] + FE_COLUMNS + ['mild_hybrid'] + DRIVE_COLUMNS
HEV_COLUMNS = [k for k, _ in KEEP] + FE_COLUMNS + DRIVE_COLUMNS
# plug-in hybrids among the names :func:`is_hybrid` matches (their charge-sustaining FTP and
# HWFE are in the list, their charge-depleting tests not always under the same test vehicle):
# plug-in, PHEV, Prime (Toyota), Energi (Ford), Recharge (Volvo), NNNh+ (Lexus), NNNe (BMW),
# Revero (Karma, a series plug-in), T8 (Volvo)
PLUG_IN_NAMES = re.compile(r'plug|phev|prime|energi|recharge|\d{3}h\+|\d{3}e\b|revero|\bt8\b',
                           re.I)
BEV_COLUMNS = [k for k, _ in BEV_KEEP] + BEV_FE_COLUMNS
# numbers a kept test must have: source column -> must be > 0 (else: finite)
NUMBERS = {'Equivalent Test Weight (lbs.)': True, 'Rated Horsepower': True,
           'Target Coef A (lbf)': False, 'Target Coef B (lbf/mph)': False,
           'Target Coef C (lbf/mph**2)': False}
# numbers that may be empty but, when given, must be numbers
OPTIONAL_NUMBERS = ('# of Gears', 'Axle Ratio', 'N/V Ratio', '# of Cylinders and Rotors')


class ListError(ValueError):
    """A Test Car List that cannot be read: one line naming the file and the problem."""


@dataclasses.dataclass
class Selection:
    """A selected subset: its rows and what was left out, counted by reason."""

    rows: list
    tests_read: int
    dropped_tests: collections.Counter
    dropped_vehicles: collections.Counter
    notes: list = dataclasses.field(default_factory=list)
    model_year: str = ''            # the most common 'Model Year' of the tests ('' if none)
    # per row of ``rows`` (gasoline only): the raw tests averaged into it,
    # {'FTP': [test rows], 'HWY': [test rows]} (:func:`repeat_rows` writes the repeats)
    tests: list = dataclasses.field(default_factory=list)

    def report_lines(self):
        """Human-readable lines: tests read, vehicles kept, every reason with its count."""
        out = [f'{self.tests_read} tests read, {len(self.rows)} vehicles selected']
        for title, counter in (('tests left out', self.dropped_tests),
                               ('vehicles left out', self.dropped_vehicles)):
            for reason, n in sorted(counter.items(), key=lambda kv: (-kv[1], kv[0])):
                out.append(f'  {title}: {n} {reason}')
        out += [f'  {note}' for note in self.notes]
        return out

    def summary_text(self):
        """One sentence: tests read, vehicles selected, what was left out by reason."""
        parts = [f'{self.tests_read} tests read, {len(self.rows)} vehicles selected']
        for title, counter in (('tests left out', self.dropped_tests),
                               ('vehicles left out', self.dropped_vehicles)):
            if counter:
                parts.append(f'{title}: ' + ', '.join(
                    f'{n} {reason}' for reason, n in
                    sorted(counter.items(), key=lambda kv: (-kv[1], kv[0]))))
        return '; '.join(parts)

    def as_dict(self):
        """JSON-ready summary of the selection."""
        return {'model_year': self.model_year, 'tests_read': self.tests_read,
                'vehicles': len(self.rows),
                'dropped_tests': dict(self.dropped_tests),
                'dropped_vehicles': dict(self.dropped_vehicles), 'notes': list(self.notes)}


def column_key(name):
    """A column name reduced to what stays across years: case, spacing, punctuation."""
    t = name.replace('\ufeff', '').strip().lower()
    t = re.sub(r'\bvehicle\b', 'veh', t)
    t = re.sub(r'\brating\b', 'ratg', t)
    t = re.sub(r'\bcoefficient\b', 'coef', t)
    t = re.sub(r'(#|\bnumber\b|\bno\.?)\s*of\b', 'of', t)
    t = re.sub(r'#|\bnumber\b', 'num', t)
    return re.sub(r'[^a-z0-9*^]', '', t).replace('^2', '**2')


for _layout in (CODED, SHORT):          # after the named layout's spellings (the messages)
    for _canonical, _name in _layout.items():
        if column_key(_name) not in {column_key(a) for a in (_canonical,) + COLUMNS[_canonical]}:
            COLUMNS[_canonical] = COLUMNS[_canonical] + (_name,)


def match_columns(header):
    """{canonical column: the header's name for it} for every column the header has."""
    by_key = {}
    for name in header:
        by_key.setdefault(column_key(name), name)
    out = {}
    for canonical, aliases in COLUMNS.items():
        for candidate in (canonical,) + aliases:
            name = by_key.get(column_key(candidate))
            if name is not None:
                out[canonical] = name
                break
    return out


def missing_message(path, canonical):
    """The error text of a missing required column."""
    aliases = ', '.join(f"'{a}'" for a in COLUMNS[canonical])
    return f"{path}: no column '{canonical}' (or alias {aliases})"


def layout(header):
    """The documented layout of a header: ``'named'``, ``'coded'`` or ``'short'``.

    Coded or short when at least three of the names that identify it (:data:`LAYOUTS`)
    are in the header, named otherwise.
    """
    keys = {column_key(h) for h in header}
    for name, (_, marks, _) in LAYOUTS.items():
        if sum(column_key(m) in keys for m in marks) >= 3:
            return name
    return 'named'


def layout_message(path, name, missing):
    """The error text of a list in the coded or short layout (``missing``: required columns)."""
    years, _, differs = LAYOUTS[name]
    shown = ', '.join(f"'{c}'" for c in missing[:4]) + (' ...' if len(missing) > 4 else '')
    return (f'{path}: the {name} layout of the model-{years} lists ({differs}) lacks '
            f'{shown}; the validation reads the named layout (model year 2009 late release '
            'and later)')


HEADER_SEARCH_ROWS = 20      # title lines above the header (EPA's spreadsheets have some)
HEADER_MIN_COLUMNS = 5       # a header names at least this many known columns


def read(path, required=None):
    """Rows of a raw Test Car List (CSV or .xlsx) as dicts keyed by the canonical names.

    ``required``: the canonical columns that must be present (default: every column of
    :data:`COLUMNS` but :data:`OPTIONAL`); an absent optional column reads as ''. The
    header is the first of the first :data:`HEADER_SEARCH_ROWS` lines that names at least
    :data:`HEADER_MIN_COLUMNS` known columns (title lines above it are skipped). Raises
    :class:`ListError` for a missing file, an unreadable or empty table, or a missing column.
    """
    path = Path(path)
    if not path.is_file():
        raise ListError(f'{path}: ' + ('is a directory' if path.is_dir() else 'no such file'))
    required = [c for c in COLUMNS if c not in OPTIONAL] if required is None else required
    table = iter(_xlsx_rows(path) if path.suffix.lower() == '.xlsx' else _csv_rows(path))
    try:
        header, names = None, {}
        for _ in range(HEADER_SEARCH_ROWS):
            line = next(table, None)
            if line is None:
                break
            if header is None:
                header, names = line, match_columns(line)     # the first line, by default
            found = match_columns(line)
            if len(found) >= HEADER_MIN_COLUMNS:
                header, names = line, found
                break
        if not header or not any(h.strip() for h in header):
            raise ListError(f'{path}: empty file (no header line)')
        missing = [c for c in required if c not in names]
        if missing and layout(header) != 'named':
            raise ListError(layout_message(path, layout(header), missing))
        if missing:
            raise ListError(missing_message(path, missing[0]))
        index = {c: header.index(n) for c, n in names.items()}
        rows = []
        for fields in table:
            if not any(f.strip() for f in fields):
                continue
            rows.append({c: (fields[i] if i < len(fields) else '') for c, i in index.items()})
    except csv.Error as exc:
        raise ListError(f'{path}: not a readable CSV ({exc})') from None
    for canonical in COLUMNS:
        if canonical not in index:
            for r in rows:
                r[canonical] = ''
    return rows


def _csv_rows(path):
    for encoding in ('utf-8-sig', 'cp1252'):
        try:
            text = path.read_text(encoding=encoding)
            break
        except UnicodeDecodeError:
            continue
    else:
        raise ListError(f'{path}: not a text CSV file')
    return csv.reader(io.StringIO(text, newline=''))


_XLSX_NS = '{http://schemas.openxmlformats.org/spreadsheetml/2006/main}'
_REL_NS = '{http://schemas.openxmlformats.org/officeDocument/2006/relationships}'


def _xlsx_rows(path):
    """Rows of the first worksheet of an .xlsx file as lists of text (no dependency)."""
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            strings = []
            if 'xl/sharedStrings.xml' in names:
                root = ElementTree.fromstring(z.read('xl/sharedStrings.xml'))
                strings = [''.join(t.text or '' for t in si.iter(f'{_XLSX_NS}t'))
                           for si in root.iter(f'{_XLSX_NS}si')]
            sheet = _first_sheet(z, names)
            root = ElementTree.fromstring(z.read(sheet))
    except (zipfile.BadZipFile, KeyError, ElementTree.ParseError) as exc:
        raise ListError(f'{path}: not a readable .xlsx workbook ({exc})') from None
    out = []
    for row in root.iter(f'{_XLSX_NS}row'):
        cells = {}
        for c in row.iter(f'{_XLSX_NS}c'):
            col = _column_index(c.get('r', ''), len(cells))
            kind = c.get('t', 'n')
            if kind == 'inlineStr':
                text = ''.join(t.text or '' for t in c.iter(f'{_XLSX_NS}t'))
            else:
                v = c.find(f'{_XLSX_NS}v')
                text = '' if v is None or v.text is None else v.text
                if kind == 's' and text:
                    text = strings[int(text)] if int(text) < len(strings) else ''
                elif kind == 'n' and text:
                    text = _number_text(text)
            cells[col] = text
        out.append([cells.get(i, '') for i in range(max(cells) + 1)] if cells else [])
    return out


def _first_sheet(z, names):
    book = ElementTree.fromstring(z.read('xl/workbook.xml'))
    first = next(book.iter(f'{_XLSX_NS}sheet'), None)
    if first is not None and 'xl/_rels/workbook.xml.rels' in names:
        rid = first.get(f'{_REL_NS}id')
        rels = ElementTree.fromstring(z.read('xl/_rels/workbook.xml.rels'))
        for rel in rels:
            if rel.get('Id') == rid:
                target = rel.get('Target', '').lstrip('/')
                return target if target.startswith('xl/') else 'xl/' + target
    return 'xl/worksheets/sheet1.xml'


def _column_index(ref, default):
    letters = re.match(r'[A-Z]*', ref.upper()).group(0)
    if not letters:
        return default
    n = 0
    for ch in letters:
        n = 26 * n + ord(ch) - 64
    return n - 1


def _number_text(text):
    """A spreadsheet number as the list's text: 3500 not 3500.0, 0.1063 not 0.10630000000001."""
    v = _float(text)
    if v is None:
        return text
    return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)


def _float(text):
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _positive(text):
    v = _float(text)
    return v is not None and v > 0


def _rating(text):
    v = _float(text)
    return v if v is not None and abs(v) < DRIVE_NOT_GIVEN else None


def drive_quality(tests):
    """Mean J2951 ratings of a group's tests: {column suffix: text} ('' = none given)."""
    out = {}
    for name, src in DRIVE_QUALITY:
        vals = [v for v in (_rating(t.get(src, '')) for t in tests) if v is not None]
        out[name] = f'{sum(vals) / len(vals):.4f}' if vals else ''
    return out


def _harmonic(values):
    values = [float(v) for v in values]
    return len(values) / sum(1.0 / v for v in values)


def unusable(row, extra=()):
    """The first column of a test row whose number cannot be used, or None."""
    for col, positive in list(NUMBERS.items()) + [(c, True) for c in extra]:
        v = _float(row.get(col, ''))
        if v is None or (positive and v <= 0):
            return col
    for col in OPTIONAL_NUMBERS:
        text = (row.get(col) or '').strip()
        if text and _float(text) is None:
            return col
    return None


def is_hybrid(row):
    """A full hybrid by its model name or engine (see :data:`HYBRID_NAMES`)."""
    model = row['Represented Test Veh Model']
    year = _float(row.get('Model Year', ''))
    for m in HYBRID_NAMES.finditer(model):
        first = HYBRID_ONLY_FROM.get(m.group(0).lower())
        if first is None or year is None or year >= first:
            return True
    return any(row['Represented Test Veh Make'].upper() == mk
               and model.upper().startswith(md)
               and abs((_float(row['Test Veh Displacement (L)']) or 0.0) - d) < 1e-6
               for mk, md, d in HYBRID_ENGINES)


def _norm(text):
    return ' '.join((text or '').split()).casefold()


def _is(text, options):
    """``text`` is one of ``options`` but for case and spacing (values drift like names)."""
    return _norm(text) in {_norm(o) for o in options}


_BEV_PROCEDURES = {_norm(k): v for k, v in BEV_PROCEDURES.items()}


def _canonical(row):
    """The codes of an output row in the 2022 spelling (class as listed, codes upper-case)."""
    for option in VEHICLE_TYPES:
        if _is(row['vehicle_type'], (option,)):
            row['vehicle_type'] = option
    for key in ('transmission_code', 'lockup', 'drive'):
        if key in row:
            row[key] = row[key].upper()
    return row


def _sort(out):
    out.sort(key=lambda r: (r['make'].lower(), r['model'].lower(), r['test_vehicle_id'],
                            r['configuration']))
    return out


def select_gasoline(rows):
    """The gasoline subset of a list's rows (see the module docstring): a :class:`Selection`.

    Output rows have the columns :data:`GASOLINE_COLUMNS` (text, as shipped).
    """
    return _select_engine_vehicles(rows, hybrids=False)


def select_hybrid(rows):
    """The full-hybrid subset of a list's rows: a :class:`Selection`.

    The same filter, grouping and averaging as :func:`select_gasoline`, the other side of
    its hybrid test: rows :func:`is_hybrid` names, without the plug-ins (a
    charge-depleting test of the same test vehicle, or a plug-in name,
    :data:`PLUG_IN_NAMES`, for plug-ins whose charge-depleting tests the list files under
    another test vehicle). One difference: an FTP without all three bag fuel economies is
    kept (Ford lists its hybrids' FTPs in two phases), its bag columns left empty and the
    vehicles counted in ``notes``. The FTP and HWFE of a full hybrid are charge-sustaining
    (SAE J1711). 48 V mild hybrids are not full hybrids: they stay with the gasoline
    vehicles. Output rows have the columns :data:`HEV_COLUMNS`.
    """
    return _select_engine_vehicles(rows, hybrids=True)


def _select_engine_vehicles(rows, hybrids):
    """:func:`select_gasoline` (``hybrids`` False) or :func:`select_hybrid` (True)."""
    cd_ids = {r['Test Vehicle ID'] for r in rows if _is(r['Test Category'], ('CD',))}
    groups = collections.OrderedDict()
    dropped = collections.Counter()
    for r in rows:
        if not _is(r['Vehicle Type'], VEHICLE_TYPES):
            dropped['not a car or light truck (Vehicle Type)'] += 1
        elif not _is(r['Test Fuel Type Description'], GASOLINE_FUELS):
            dropped['not on certification gasoline (Test Fuel Type Description)'] += 1
        elif not _is(r['Analytically Derived FE?'], MEASURED):
            dropped['analytically derived, not measured'] += 1
        elif r['Test Vehicle ID'] in cd_ids:
            dropped['plug-in (its test vehicle has a charge-depleting test)'] += 1
        elif not hybrids and is_hybrid(r):
            dropped['full hybrid (model name or engine)'] += 1
        elif hybrids and not is_hybrid(r):
            dropped['not a full hybrid (model name or engine)'] += 1
        elif hybrids and PLUG_IN_NAMES.search(r['Represented Test Veh Model']):
            dropped['plug-in (model name)'] += 1
        elif (_is(r['Test Category'], ('FTP',))
              and _is(r['Test Procedure Description'], FTP_PROCEDURES)):
            if not hybrids and not all(_positive(r[f'FE Bag {i}']) for i in (1, 2, 3)):
                dropped['FTP without all three bag fuel economies'] += 1
                continue
            bad = unusable(r, ('RND_ADJ_FE', 'Test Veh Displacement (L)'))
            if bad:
                dropped[f'unusable number in {bad}'] += 1
                continue
            groups.setdefault(_gasoline_key(r), {'FTP': [], 'HWY': []})['FTP'].append(r)
        elif _is(r['Test Category'], ('HWY',)) and _is(r['Test Procedure Description'],
                                                       ('HWFE',)):
            if not _positive(r['RND_ADJ_FE']):
                dropped['HWFE without a fuel economy (RND_ADJ_FE)'] += 1
                continue
            bad = unusable(r, ('Test Veh Displacement (L)',))
            if bad:
                dropped[f'unusable number in {bad}'] += 1
                continue
            groups.setdefault(_gasoline_key(r), {'FTP': [], 'HWY': []})['HWY'].append(r)
        else:
            dropped['another test (not FTP or HWFE)'] += 1
    out = []
    vehicles = collections.Counter()
    no_bags = 0
    for tests in groups.values():
        if not tests['FTP'] or not tests['HWY']:
            vehicles['without both an FTP and an HWFE test'] += 1
            continue
        row = _canonical({name: tests['FTP'][0][src].strip() for name, src in KEEP})
        f = tests['FTP']
        row['ftp_mpg'] = f'{_harmonic([t["RND_ADJ_FE"] for t in f]):.4f}'
        bags = all(_positive(t[f'FE Bag {i}']) for t in f for i in (1, 2, 3))
        no_bags += not bags
        for i in (1, 2, 3):
            row[f'ftp_bag{i}_mpg'] = (f'{_harmonic([t[f"FE Bag {i}"] for t in f]):.4f}'
                                      if bags else '')
        row['hwfe_mpg'] = f'{_harmonic([t["RND_ADJ_FE"] for t in tests["HWY"]]):.4f}'
        if not hybrids:
            row['mild_hybrid'] = 'Y' if MILD_HYBRID_NAMES.search(row['model']) else 'N'
        for test, kind in (('ftp', 'FTP'), ('hwfe', 'HWY')):
            for name, text in drive_quality(tests[kind]).items():
                row[f'{test}_{name}'] = text
        out.append((row, tests))
    out = _sort_with_tests(out)
    notes = [f'{no_bags} vehicles without all three bag fuel economies (FTP composite only)'
             ] if no_bags else []
    return Selection([r for r, _ in out], len(rows), dropped, vehicles, notes,
                     model_year=model_year(rows), tests=[t for _, t in out])


def _sort_with_tests(pairs):
    order = _sort([dict(r, _i=i) for i, (r, _) in enumerate(pairs)])
    return [pairs[r['_i']] for r in order]


# the shipped repeats of the gasoline subset (config/validation/epa_2022_gasoline_repeats.csv):
# one row per distinct test of a vehicle with two or more distinct tests of one kind; the
# vehicle's key columns as in the subset, then the test's results
REPEAT_COLUMNS = ['test_vehicle_id', 'configuration', 'etw_lb', 'axle_ratio', 'nv_ratio',
                  'target_a_lbf', 'target_b_lbf_per_mph', 'target_c_lbf_per_mph2',
                  'test_number', 'test', 'fe_mpg', 'bag2_mpg', 'bag3_mpg']
REPEAT_KEY = REPEAT_COLUMNS[:8]


def distinct_tests(tests):
    """The tests of a list of test rows with the same test listed twice kept once.

    Two rows with the same non-empty ``Test Number`` are one test (the list repeats a test
    for every version it represents); rows without a number are all kept.
    """
    seen, out = set(), []
    for t in tests:
        number = (t.get('Test Number') or '').strip()
        if number and number in seen:
            continue
        seen.add(number)
        out.append(t)
    return out


def repeat_rows(selection):
    """Rows (:data:`REPEAT_COLUMNS`) of every distinct test of a repeated kind.

    For each selected gasoline vehicle and test kind (``FTP``, ``HWY``) with two or more
    distinct tests (:func:`distinct_tests`), one row per test: the FTP's adjusted fuel
    economy and bags 2 and 3, the HWFE's fuel economy [mpg], as the list gives them.
    """
    out = []
    for row, tests in zip(selection.rows, selection.tests):
        for kind in ('FTP', 'HWY'):
            kept = distinct_tests(tests[kind])
            if len(kept) < 2:
                continue
            for t in kept:
                r = {k: row[k] for k in REPEAT_KEY}
                r.update(test_number=(t.get('Test Number') or '').strip(), test=kind,
                         fe_mpg=t['RND_ADJ_FE'].strip(),
                         bag2_mpg=t['FE Bag 2'].strip() if kind == 'FTP' else '',
                         bag3_mpg=t['FE Bag 3'].strip() if kind == 'FTP' else '')
                out.append(r)
    return out


def model_year(rows):
    """The most common ``Model Year`` of a list's rows, as text ('' when none is given)."""
    years = collections.Counter(r.get('Model Year', '').strip() for r in rows)
    years.pop('', None)
    return years.most_common(1)[0][0] if years else ''


def _gasoline_key(r):
    return tuple(r[src] for _, src in KEEP[2:4] + KEEP[-6:])


def kwh_per_100mi(value):
    """(wall energy [kWh/100 mi], source unit) of a BEV result: MPGe or kWh/100 mi.

    Values below :data:`KWH_PER_100MI_BELOW` are already kWh/100 mi; an MPGe value is
    converted with 33.705 kWh per gallon equivalent: 100 · 33.705 / MPGe.
    """
    v = float(value)
    return (v, 'kWh/100mi') if v < KWH_PER_100MI_BELOW else (100.0 * KWH_PER_GALLON_E / v, 'MPGe')


def select_bev(rows):
    """The battery-electric subset (see the module docstring): a :class:`Selection`.

    Output rows have the columns :data:`BEV_COLUMNS`; an entry error (highway/city ratio
    outside :data:`BEV_RATIO_RANGE`) is named in ``notes``.
    """
    groups = collections.OrderedDict()
    dropped = collections.Counter()
    for r in rows:
        if not _is(r['Test Fuel Type Description'], ('Electricity',)):
            dropped['not electricity (Test Fuel Type Description)'] += 1
        elif not _is(r['Test Category'], ('CD',)):
            dropped['not a charge-depleting test'] += 1
        elif r['# of Cylinders and Rotors'].strip():
            dropped['plug-in hybrid (has cylinders)'] += 1
        elif not _is(r['Analytically Derived FE?'], MEASURED):
            dropped['analytically derived, not measured'] += 1
        elif not r['RND_ADJ_FE'].strip():
            dropped['no result (RND_ADJ_FE empty)'] += 1
        elif _norm(r['Test Procedure Description']) not in _BEV_PROCEDURES:
            dropped['another charge-depleting test (not UDDS or highway)'] += 1
        elif not _positive(r['RND_ADJ_FE']):
            dropped['unusable number in RND_ADJ_FE'] += 1
        elif unusable(r):
            dropped[f'unusable number in {unusable(r)}'] += 1
        else:
            kind = _BEV_PROCEDURES[_norm(r['Test Procedure Description'])]
            key = tuple(r[src] for _, src in BEV_KEEP[2:4] + BEV_KEEP[9:])
            groups.setdefault(key, {'udds': [], 'hwfet': [], 'first': r})[kind].append(r)
    out = []
    vehicles = collections.Counter()
    notes = []
    for g in groups.values():
        if not g['udds'] or not g['hwfet']:
            vehicles['without both charge-depleting tests'] += 1
            continue
        row = _canonical({name: g['first'][src].strip() for name, src in BEV_KEEP})
        units = set()
        for kind in ('udds', 'hwfet'):
            vals = [kwh_per_100mi(t['RND_ADJ_FE']) for t in g[kind]]
            units.update(u for _, u in vals)
            row[f'{kind}_kwh_per_100mi'] = f'{sum(v for v, _ in vals) / len(vals):.4f}'
        row['source_unit'] = '+'.join(sorted(units))
        ratio = float(row['hwfet_kwh_per_100mi']) / float(row['udds_kwh_per_100mi'])
        if not BEV_RATIO_RANGE[0] <= ratio <= BEV_RATIO_RANGE[1]:
            vehicles['highway/city energy ratio outside '
                     f'{BEV_RATIO_RANGE[0]}-{BEV_RATIO_RANGE[1]} (entry error)'] += 1
            notes.append(f"dropped {row['make']} {row['model']} {row['test_vehicle_id']}: "
                         f'highway/city energy ratio {ratio:.2f}')
            continue
        out.append(row)
    return Selection(_sort(out), len(rows), dropped, vehicles, notes, model_year(rows))


GASOLINE_REQUIRED = [c for c in COLUMNS if c not in OPTIONAL]
BEV_REQUIRED = [c for c in GASOLINE_REQUIRED if c not in (
    'Test Veh Displacement (L)', 'Transmission Lockup?', 'FE Bag 1', 'FE Bag 2', 'FE Bag 3')]


def gasoline_subset(path):
    """Read the raw list at ``path`` and select its gasoline subset (:class:`Selection`)."""
    return select_gasoline(read(path, GASOLINE_REQUIRED))


def hybrid_subset(path):
    """Read the raw list at ``path`` and select its full-hybrid subset (:class:`Selection`)."""
    return select_hybrid(read(path, GASOLINE_REQUIRED))


def bev_subset(path):
    """Read the raw list at ``path`` and select its BEV subset (:class:`Selection`)."""
    return select_bev(read(path, BEV_REQUIRED))


def write_subset(rows, path, columns):
    """Write selected rows as the shipped subset CSV (Unix line ends, header first)."""
    with open(path, 'w', newline='') as fh:
        w = csv.DictWriter(fh, columns, lineterminator='\n')
        w.writeheader()
        w.writerows(rows)
