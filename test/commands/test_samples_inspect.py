"""``aero-sysid samples`` and ``inspect`` (and fit's offline settings) on an emulated recorder.

A 10 Hz recorder with stamp jitter, an IMU off the CG and a boom vane, no thrust topic
(aero_sysid/sim/recorder.py); the commands run in-process through ``aero_sysid.cli.main``.
"""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from aero_sysid.cli import main
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.quality import bag_span
from aero_sysid.sampling.sampler import offline_config, sample_bag, SamplerConfig
from aero_sysid.sampling.vehicle import SensorGeometry
from aero_sysid.shipped import shipped_path
from aero_sysid.sim.bag_export import write_bag
from aero_sysid.sim.flight import simulate
from aero_sysid.sim.recorder import record, RECORDERS

CONFIG = shipped_path('config/rpv.yaml')
REC = RECORDERS['10hz']


@pytest.fixture(scope='module')
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The recorder's bag and a vehicle file placing its sensors (no sampler section)."""
    root = tmp_path_factory.mktemp('recorder')
    vehicle = load_vehicle(CONFIG)
    flight = simulate(vehicle, ('trim:duration=1', '3211:amplitude=0.05,unit=0.3,settle=2',
                                'sweep:amplitude=0.035,duration=8,f_start=0.3,f_end=2.5'),
                      seed=4)
    bag = write_bag(record(flight, REC, seed=5), root / 'flight')
    block = ''.join(f'      {k}: {v}\n' for k, v in vehicle.to_parameters().items())
    params = root / 'vehicle.yaml'
    params.write_text('/**:\n  ros__parameters:\n    vehicle:\n' + block
                      + f'      imu_position: {list(REC.imu_position)}\n'
                      + f'      air_data_position: {list(REC.air_data_position)}\n')
    return bag, params


def test_samples_writes_the_window_of_the_flight(files, tmp_path, capsys):
    bag, params = files
    out = tmp_path / 'samples.csv'
    assert main(['samples', str(bag), '--vehicle', str(params), '--out', str(out),
                 '--segment', '2.05:6.05', '--segment', '8.05:9.05']) == 0
    printed = capsys.readouterr().out
    assert 'centred differentiator, window 0.08 s' in printed
    assert 'INCLUDE PROPULSION' in printed          # the recorder has no thrust topic
    assert 'rejected: none' in printed
    rows = list(csv.DictReader(out.open()))
    time = np.array([float(r['time']) for r in rows])
    windows = ((time >= 2.05) & (time <= 6.05)) | ((time >= 8.05) & (time <= 9.05))
    assert np.all(windows)
    # 10 Hz: 4 s and 1 s of samples (the windows' ends half a period from any stamp).
    assert len(rows) == 40 + 10
    geometry = SensorGeometry(REC.imu_position, REC.air_data_position)
    whole = sample_bag(bag, load_vehicle(params), offline_config(SamplerConfig(order=2), set()),
                       geometry=geometry)
    since = whole.stamps - bag_span(bag)[0] / 1e9      # seconds from the first message
    chosen = whole.subset(((since >= 2.05) & (since <= 6.05))
                          | ((since >= 8.05) & (since <= 9.05)))
    # written with 9 significant digits
    np.testing.assert_allclose([float(r['Cm']) for r in rows], chosen.coefficient('Cm'),
                               rtol=1e-8, atol=1e-12)
    assert {r['thrust'] for r in rows} == {'0'} and {r['air_velocity'] for r in rows} == {'1'}


def test_a_window_outside_the_bag_names_its_span(files, tmp_path, capsys):
    bag, params = files
    out = tmp_path / 'late.csv'
    assert main(['samples', str(bag), '--vehicle', str(params), '--out', str(out),
                 '--start', '500']) == 2
    err = capsys.readouterr().err
    assert 'outside the bag, which spans 0 to 13.' in err and not out.exists()
    assert main(['samples', str(bag), '--vehicle', str(params), '--out', str(out),
                 '--segment', '5-9']) == 2
    assert 'expected START:END' in capsys.readouterr().err


def test_inspect_reports_rates_jitter_and_excitation(files, tmp_path, capsys):
    bag, params = files
    assert main(['inspect', str(bag), '--vehicle', str(params), '--out', str(tmp_path)]) == 0
    report = json.loads((tmp_path / 'quality.json').read_text())
    imu = report['topics']['imu']
    assert imu['rate'] == pytest.approx(10.0, abs=1e-3)   # the median step: 5 us jitter
    assert 0 < imu['jitter'] < 10e-6                        # steps move by at most 2 x 5 us
    assert imu['gaps'] == 0 and imu['backward'] == 0
    inputs = report['excitation']['inputs']
    assert inputs['elevator']['determinable']
    assert inputs['elevator']['band_hz'][1] <= 5.0          # below Nyquist of 10 Hz
    assert (tmp_path / 'states.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'condition number' in capsys.readouterr().out


def test_inspect_measures_the_air_rotation_turbulence_brings(files, tmp_path, capsys):
    bag, params = files
    assert main(['inspect', str(bag), '--vehicle', str(params), '--out', str(tmp_path)]) == 0
    calm = json.loads((tmp_path / 'quality.json').read_text())['gust_rotation']['q_gust_hat']
    # Calm air and a noise-free recorder: odometry and the CG-corrected vane agree, and the
    # wind is rounding (measured 2.6e-6 of q_hat's spread).
    assert calm < 1e-3
    flight = simulate(load_vehicle(CONFIG), ('trim:duration=1',
                                             '3211:amplitude=0.05,unit=0.3,settle=2'),
                      seed=4, turbulence='moderate')
    rough = write_bag(record(flight, REC, seed=5), tmp_path / 'turbulent')
    assert main(['inspect', str(rough), '--vehicle', str(params), '--out',
                 str(tmp_path / 'rough')]) == 0
    report = json.loads((tmp_path / 'rough' / 'quality.json').read_text())
    # Moderate Dryden gusts on this card: the wind's gradient is a sizeable share of the pitch
    # rate (measured 0.34; 0.18 at the light level), far above the calm flight's rounding.
    assert report['gust_rotation']['q_gust_hat'] > 0.1
    assert "the air's own rotation" in capsys.readouterr().out


def test_fit_prints_its_offline_settings_and_takes_windows(files, tmp_path, capsys):
    bag, params = files
    with pytest.raises(SystemExit):
        main(['fit', '--help'])
    assert 's from the bag start' in capsys.readouterr().out
    model = tmp_path / 'model.pt'
    assert main(['fit', str(bag), '--vehicle', str(params), '--model', str(model),
                 '--segment', '1:12', '--hidden', '4', '--ensemble', '1', '--epochs', '5',
                 '--seed', '1']) == 0
    printed = capsys.readouterr().out
    assert 'sampler settings: centred differentiator' in printed
    assert 'INCLUDE PROPULSION' in printed and model.exists()
