"""The outside-FDM study (JSBSim development aircraft): network against OLS against the truth.

The fast test flies short pa28 flights (40 s at 50 Hz: the trim, the elevator doublet and
3-2-1-1, the aileron manoeuvres) and scores the longitudinal group, with α̇̂ among the inputs,
on the calm flight; the full study (every development aircraft, three seeds) is marked slow.
The calibration test runs the study's whole path for pa28 on the same flights plus the turbulent
check flight (both groups, both checks) and checks its shape, not its figures (those are the
measurement in docs/results.md). A calm-air training pair is flown beside the turbulent one
without touching it.
Without α̇̂ the perfect-label property does not hold in turbulence (measured on pa28, 40 s:
perfect-label Cm NRMS above the network's): the gusts make α̇ independent of the other inputs,
so the exact Cm labels carry a Cm_α̇ α̇ term no α̇-free model can fit, and the network fitted to
them spends its capacity on it.
"""

from dataclasses import replace
import json
import math

import numpy as np
import pytest

pytest.importorskip('jsbsim', reason='jsbsim (requirements.txt) is not installed')

from aero_sysid import cli  # noqa: E402
from aero_sysid.commands.samples import offline_settings  # noqa: E402
from aero_sysid.errors import ConfigError  # noqa: E402
from aero_sysid.identification.baselines import OlsModel  # noqa: E402
from aero_sysid.identification.checkpoint import load_model  # noqa: E402
from aero_sysid.identification.errors_in_variables import white_inputs  # noqa: E402
from aero_sysid.identification.roll_gust import roll_gust_bias  # noqa: E402
from aero_sysid.identification.training import fit_model  # noqa: E402
from aero_sysid.identification.uncertainty import NoiseModel  # noqa: E402
from aero_sysid.studies import outside_fdm as of  # noqa: E402
from aero_sysid.studies.rpv_study import evaluate, Fit  # noqa: E402
from aero_sysid.studies.seed_spread import nrms_difference_standard_error  # noqa: E402

SHORT = of.StudyConfig(aircraft=('pa28',), seeds=(0,), duration=40.0, alpha_dot=True,
                       training=replace(of.TRAINING, ensemble=1))


@pytest.fixture(scope='module')
def pa28_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp('pa28')
    of.fly_flights('pa28', folder, SHORT)
    return folder


@pytest.fixture(scope='module')
def pa28(pa28_folder):
    folder = pa28_folder
    paths = of.fly_flights('pa28', folder, SHORT)
    settings = offline_settings(folder / of.VEHICLE_FILE)
    group = SHORT.group('longitudinal')
    samples, perfect = of.training_samples(paths['train'], settings, group)
    validation, _ = of.training_samples(paths['validation'], settings, group)
    check = of.check_flight(paths['calm'], settings, group)
    ols = OlsModel.fit(samples)
    network, report = fit_model(samples, SHORT.training, validation=validation)
    ideal, ideal_report = fit_model(perfect, SHORT.training)
    return (evaluate(Fit(network, ols, report, len(samples)), check),
            evaluate(Fit(ideal, ols, ideal_report, len(perfect)), check))


@pytest.mark.parametrize('coefficient', ['CL', 'Cm'])
def test_network_is_not_worse_than_ols_on_the_calm_flight(pa28, coefficient):
    main, _ = pa28
    net, ols = (main.scores[m].nrms[coefficient] for m in ('network', 'ols'))
    se = nrms_difference_standard_error(main, coefficient)
    # Two standard errors of the network − OLS NRMS difference on this flight (the amount it
    # would move on another flight of the same card), plus 1e-6 relative: where the guard kept
    # OLS the two are the same linear model, one carried through the network's scalers and
    # torch's kernels; that round trip moved CL's NRMS by +1.6e-7 relative with
    # MKL_CBWR=COMPATIBLE and by -5.6e-8 natively and with AVX2 (the regressors, gust inputs
    # among them, are ill-conditioned), and 1e-6 is still far below any real loss (a standard
    # error here is >= 1e-3 of the figure).
    assert net <= ols + 2.0 * se + 1e-6 * ols


@pytest.mark.parametrize('coefficient', ['CL', 'Cm'])
def test_perfect_labels_are_at_least_as_good_as_measured_ones(pa28, coefficient):
    main, ideal = pa28
    net = main.scores['network'].nrms[coefficient]
    perfect = ideal.scores['network'].nrms[coefficient]
    se = nrms_difference_standard_error(main, coefficient)
    # Exact labels at the true inputs hold no sensor noise and no differentiation error, so
    # the same network fitted to them is no worse, up to the seed-to-seed and flight-to-flight
    # movement of a figure, bounded by two standard errors of the network − OLS difference.
    assert perfect <= net + 2.0 * se


def test_calibration_scores_every_reported_derivative_on_both_checks(pa28_folder):
    config = replace(SHORT, calibration=True)
    run = of.run_aircraft('pa28', pa28_folder, config)
    scores, calibration = run.figures, run.calibration
    assert run.repeats == [] and run.repeat_figures == []
    assert (pa28_folder / 'turbulent').exists()
    rows = {(c.group, c.check): c for c in calibration}
    assert sorted(rows) == sorted((g, c) for g in of.GROUPS for c in of.CALIBRATION_CHECKS)
    for (group, _), row in rows.items():
        pairs = config.group(group).pairs
        # One row per reported derivative, in the order the study reports them.
        assert [d.name for d in row.derivatives] == [f'{c}/{n}' for c, n in pairs]
        assert {f'{c}_{n}' for c, n in pairs} <= {s.figure for s in scores if s.group == group}
        assert row.n_samples > 0
        for d in row.derivatives:
            assert 0.0 <= d.coverage <= 1.0, d
            assert d.median_std > 0.0 and d.median_error >= 0.0, d
    table = of.format_calibration_table(calibration)
    assert sum(line.startswith('| pa28 | 0 |') for line in table.splitlines()) == sum(
        len(config.group(g).pairs) for g in of.GROUPS)


def test_repeated_training_pairs_score_the_sigma_across_flights(pa28_folder):
    config = replace(SHORT, calibration=True, repeats=2)
    run = of.run_aircraft('pa28', pa28_folder, config)
    repeated = run.repeats
    # Each repeat is a new pair of flights (its own noise and turbulence seeds), fitted and
    # scored on the study's checks: 2 repeats x 2 groups x 2 checks.
    settings = offline_settings(pa28_folder / of.VEHICLE_FILE)
    group = config.group('lateral')
    first = of.training_samples(pa28_folder / 'repeat0' / 'train', settings, group)[0]
    second = of.training_samples(pa28_folder / 'repeat1' / 'train', settings, group)[0]
    train = of.training_samples(pa28_folder / 'train', settings, group)[0]
    assert not np.allclose(first.inputs[:100], second.inputs[:100])
    assert not np.allclose(first.inputs[:100], train.inputs[:100])
    assert sorted((c.group, c.seed, c.check) for c in repeated) == sorted(
        (g, r, c) for g in of.GROUPS for r in range(2) for c in of.CALIBRATION_CHECKS)
    # The table: one row per derivative and check over both flights, the mean of their
    # coverages, and how many flights reach 0.80.
    table = of.format_repeats_table(repeated)
    rows = {tuple(x.strip().strip('*') for x in line.split('|')[2:4]): line.split('|')
            for line in table.splitlines() if line.startswith('| pa28 |')}
    assert len(rows) == sum(len(config.group(g).pairs) for g in of.GROUPS) * 2
    for c in repeated:
        for d in c.derivatives:
            cells = rows[(d.name, c.check)]
            flights = [e for o in repeated if (o.group, o.check) == (c.group, c.check)
                       for e in o.derivatives if e.name == d.name]
            assert int(cells[4]) == 2
            assert float(cells[5].strip().strip('*')) == pytest.approx(
                np.mean([e.coverage for e in flights]), abs=0.005)   # printed to 2 digits
            assert int(cells[6]) == sum(e.coverage >= 0.8 for e in flights)
            # The σ scale: the RMS over the flights of each one's median error / median σ.
            z = [e.median_error / e.median_std for e in flights]
            assert float(cells[8].strip().strip('*').split()[0]) == pytest.approx(
                math.sqrt(np.mean(np.square(z))), abs=0.005)
    assert f'{len(rows)} figures: ' in table
    # Against the flights' scatter: the verdicts counted, and per check the share of every
    # figure's flights whose median error is inside 1.645 median σ.
    verdicts = [f.verdict for f in of.across_flights(repeated)]
    pooled = []
    for c in of.CALIBRATION_CHECKS:
        inside = [e.median_error <= of.Z90 * e.median_std
                  for o in repeated if o.check == c for e in o.derivatives]
        pooled.append(f'{c} {np.mean(inside):.2f} of {len(inside)}')
    assert table.splitlines()[-1] == (
        "Against the scatter over the flights (the σ scale's 90 % interval): "
        f'{verdicts.count("consistent")} consistent, {verdicts.count("too wide")} too wide, '
        f'{verdicts.count("too narrow")} too narrow. Each flight\'s interval holding its '
        f'median truth (a calibrated σ: 0.90): {", ".join(pooled)}.')
    of.repeats_figure(repeated, pa28_folder / 'repeats.png')
    assert (pa28_folder / 'repeats.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    # OLS is fitted to each repeated pair too and scored on the calm flight: its derivative
    # error there is its slope's, constant over the flight, against the recorded reference,
    # computed here from the coefficients' matrix, not through the study's evaluation.
    check = of.check_flight(pa28_folder / 'calm', settings, group)
    linear = check.alpha < of.LINEAR_ALPHA
    ols = {r: OlsModel.fit(of.training_samples(pa28_folder / f'repeat{r}' / 'train', settings,
                                                group)[0]) for r in range(2)}
    scores = {(s.seed, s.figure): s for s in run.repeat_figures if s.group == 'lateral'}
    for c, n in group.pairs:
        truth = check.reference[f'{c}_{n}'][linear]
        for r in range(2):
            slope = ols[r].theta[group.coefficients.index(c), 1 + group.inputs.index(n)]
            # The study's figure carries the slope through the model's scalers: ~1e-12 relative.
            assert scores[(r, f'{c}_{n}')].values['ols'] == pytest.approx(
                np.median(np.abs(slope - truth) / np.abs(truth)), rel=1e-9)
            assert math.isnan(scores[(r, f'{c}_{n}')].values['perfect'])   # none fitted
    # Paired over the flights: the mean network − OLS difference and its standard error, the
    # flights' sample standard deviation over √2.
    paired = {(f.aircraft, f.figure): f for f in of.paired_across_flights(run.repeat_figures)}
    for (_, figure), f in paired.items():
        d = [s.values['network'] - s.values['ols'] for s in run.repeat_figures
             if s.figure == figure]
        assert len(d) == 2
        assert f.standard_error == pytest.approx(abs(d[0] - d[1]) / 2.0, rel=1e-12)
        assert f.loses == (np.mean(d) > f.standard_error + of.SAME_MODEL * np.mean(f.ols))
        # Two flights: the paired t has one degree of freedom, a Cauchy variable, whose tail
        # is 1/2 − atan(t)/π in closed form.
        if f.differs:
            t = np.mean(d) / f.standard_error
            assert f.p_value == pytest.approx(0.5 - math.atan(t) / math.pi, abs=1e-12)
            assert f.chance_of_losing == pytest.approx(0.25, abs=1e-12)
        else:
            assert math.isnan(f.p_value) and f.chance_of_losing == 0.0
    table = of.format_paired_table(run.repeat_figures).splitlines()
    assert sum(line.startswith('| pa28 |') for line in table) == len(paired)
    assert table[-3].startswith(f'{len(paired)} figures: ')
    tested = sum(f.differs for f in paired.values())
    assert table[-1].startswith(f'The network is not OLS on some flight in {tested} figures. '
                                f'Were it exactly as good as OLS it would lose beyond one '
                                f'standard error on about {0.25 * tested:.1f} of them')
    of.paired_figure(run.repeat_figures, pa28_folder / 'paired.png')
    assert (pa28_folder / 'paired.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    with pytest.raises(ConfigError, match='repeats'):
        replace(SHORT, repeats=2)                     # needs the calibration's checks


def test_lateral_rates_and_controls_enter_the_network_linearly(pa28_folder):
    group = SHORT.group('lateral')
    paths = of.fly_flights('pa28', pa28_folder, SHORT)
    settings = offline_settings(pa28_folder / of.VEHICLE_FILE)
    samples, _ = of.training_samples(paths['train'], settings, group)
    # Without the guard, so that the MLP is in every output (on this short flight the guard
    # hands all three back to OLS, and the test would hold for any MLP inputs).
    network, _ = fit_model(samples, replace(group.training(SHORT.training), guard_ols=False))
    check = of.check_flight(paths['calm'], settings, group)
    _, jacobian = network.evaluate(check.samples.inputs)
    names = list(samples.input_names)
    for c, n in (('Cl', 'p_hat'), ('Cl', 'aileron'), ('Cn', 'r_hat'), ('Cn', 'rudder')):
        column = jacobian[:, samples.coefficient_names.index(c), names.index(n)]
        # Hidden from the MLP, the input has one slope for the whole flight: the MLP's weights
        # from it are exactly zero, so the derivative is the linear path's slope at every
        # sample up to the rounding of the scalers (~1e-15 relative; 1e-12 with margin).
        np.testing.assert_allclose(column, column[0], rtol=1e-12)
    # β is in the MLP: its derivative moves along the flight by more than rounding.
    cn_beta = jacobian[:, samples.coefficient_names.index('Cn'), names.index('beta')]
    assert np.std(cn_beta) > 1e-6 * np.abs(np.mean(cn_beta))
    assert SHORT.to_dict()['mlp_inputs'] == {'longitudinal': ['alpha', 'q_hat', 'airspeed',
                                                              'alpha_dot_hat'],
                                             'lateral': ['alpha', 'beta']}


def test_a_calm_air_training_pair_is_flown_beside_the_turbulent_one(pa28_folder):
    calm = replace(SHORT, training_turbulence='none')
    assert {n: s.turbulence for n, s in calm.flights.items()} == {
        'train': 'none', 'validation': 'none', 'calm': 'none'}
    before = {n: (pa28_folder / n / 'metadata.yaml').stat().st_mtime_ns
              for n in ('train', 'validation', 'calm')}
    paths = of.fly_flights('pa28', pa28_folder, calm)
    assert paths['train'] == pa28_folder / 'train_none'
    assert paths['validation'] == pa28_folder / 'validation_none'
    assert paths['calm'] == pa28_folder / 'calm'          # the scoring flight is shared
    # The moderate-turbulence flights are neither flown again nor replaced.
    assert before == {n: (pa28_folder / n / 'metadata.yaml').stat().st_mtime_ns
                      for n in ('train', 'validation', 'calm')}
    assert calm.to_dict()['training_turbulence'] == 'none'


def test_the_input_noise_correction_takes_calm_air_noise_out_and_leaves_turbulence(pa28_folder,
                                                                                 tmp_path,
                                                                                 capsys):
    calm = replace(SHORT, training_turbulence='none', input_noise_correction=True)
    paths = of.fly_flights('pa28', pa28_folder, calm)
    settings = offline_settings(pa28_folder / of.VEHICLE_FILE)
    group = calm.group('longitudinal')
    samples = of.training_samples(paths['train'], settings, group)[0]
    check = of.check_flight(paths['calm'], settings, group)
    i, j = samples.coefficient_names.index('CL'), samples.input_names.index('alpha')
    truth = check.reference['CL_alpha']
    error = {name: float(np.median(np.abs(model.jacobian(check.true_inputs)[:, i, j] - truth)
                                   / np.abs(truth)))
             for name, model in (('plain', OlsModel.fit(samples)),
                                 ('corrected', of._ols(samples, calm)))}
    # Against JSBSim's own lift slope on the calm check flight: in calm air the sensors' noise
    # is the inputs' only error, and taking it out cuts least squares' CL_α error by more than
    # a factor 3 (measured on this 40 s flight, α corrected, V and δt left to the σ: median
    # relative error 0.219 -> 0.058).
    assert error['corrected'] < error['plain'] / 3, error
    # In moderate turbulence the gusts' own fast α and V read as noise at lag 2 (their
    # measurement grows with the lag), so neither is corrected: the σ keeps their bias.
    turbulent = of.training_samples(paths['train'].parent / 'train', settings,
                                    SHORT.group('longitudinal'))[0]
    white = dict(zip(turbulent.input_names, white_inputs(turbulent)))
    assert not white['alpha'] and not white['airspeed']
    assert all(white_inputs(samples)[[samples.input_names.index(n) for n in ('alpha',
                                                                          'airspeed')]])
    # fit --correct-input-noise on the calm bag: α's noise is taken out, and fit says which
    # inputs it left to the σ (V and δt: their noise is over half the variance this flight
    # gives them).
    model = tmp_path / 'model.pt'
    assert cli.main(['fit', str(paths['train']), '--vehicle', str(pa28_folder / of.VEHICLE_FILE),
                     '--model', str(model), '--hidden', '4', '--ensemble', '1', '--epochs', '5',
                     '--correct-input-noise']) == 0
    out = capsys.readouterr().out
    assert 'slopes corrected for the measured noise of alpha' in out
    assert 'airspeed' in out.split('slopes corrected for the measured noise of')[1]
    assert 'alpha' in NoiseModel.from_model(load_model(model)).input_noise_corrected


def test_study_config_and_command_refuse_bad_input(tmp_path, capsys):
    with pytest.raises(ConfigError, match='guard'):
        of.StudyConfig(guard='both')
    assert cli.main(['outside-fdm', '--out', str(tmp_path), '--aircraft', 'c172p']) == 2
    assert 'held back' in capsys.readouterr().err
    assert cli.main(['outside-fdm', '--out', str(tmp_path), '--flights', str(tmp_path / 'f'),
                     '--aircraft', 'pa28', '--training-turbulence', 'gale']) == 2
    err = capsys.readouterr().err
    assert 'training turbulence' in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / 'f' / 'pa28').exists()        # refused before anything is flown


@pytest.mark.slow
@pytest.mark.xfail(reason='the bar is not met yet: see docs/results.md, Outside flight '
                          'models (JSBSim)', strict=False)
def test_full_study_network_never_loses_to_ols(tmp_path):
    result = of.run_study(tmp_path, of.StudyConfig())
    # Per figure the network may lose to OLS on one of the three seeds by more than that
    # figure's standard error (a one-standard-error band is crossed by chance about one time
    # in six); on the median over seeds it may not.
    for entry in of.summary(result['figures']):
        assert entry['seeds_losing'] <= 1, entry
        assert (entry['network']['median']
                <= entry['ols']['median'] + entry['standard_error'] + 1e-9), entry


@pytest.mark.parametrize('group, rate, gust, sign', [('longitudinal', 'q_hat', 'q_gust_hat', 1),
                                                     ('lateral', 'r_hat', 'r_gust_hat', -1)])
def test_gust_inputs_carry_the_air_rotation_the_gyro_misses(pa28_folder, group, rate, gust,
                                                            sign):
    paths = of.fly_flights('pa28', pa28_folder, SHORT)
    settings = offline_settings(pa28_folder / of.VEHICLE_FILE)
    samples, perfect = of.training_samples(paths['train'], settings, SHORT.group(group))
    names = list(samples.input_names)
    # JSBSim's rate truth is relative to the air (velocities/[pqr]-aero-rad_sec): the gyro's
    # rate minus it is the turbulence's rotation, plus the gyro's noise and bias.
    missed = samples.inputs[:, names.index(rate)] - perfect.inputs[:, names.index(rate)]
    estimate = samples.inputs[:, names.index(gust)]
    assert np.all(perfect.inputs[:, names.index(gust)] == 0.0)
    # The flights turn JSBSim's turbulence frame with the heading, so its pitch gust is the
    # frozen field's, the sampler's form (+), and its yaw gust, formed with the same sign as
    # its pitch gust, the opposite (-; jsbsim_flight._face_turbulence). Before that the signs
    # followed the trim's round-off wind (this flight: -0.96 and +0.94). Measured on this
    # flight: +0.96 and -0.94, where the gyro's rate correlates with the air-relative one at
    # 0.92 and 0.55 (0.28 and 0.70 before). 0.8 leaves room for the sensor noise on the two
    # velocities whose change the lags take; without the input the figure does not exist (0),
    # and with the frame left to the round-off its sign is the coin's.
    r = np.corrcoef(estimate, missed)[0, 1]
    assert sign * r > 0.8, r
    # In calm air they would be sensor noise only: the study leaves them out there.
    assert gust not in replace(SHORT, training_turbulence='none').group(group).inputs


def _roll_damping(paths: dict, folder) -> tuple[float, float, float, float]:
    """Predicted f and σ_w, OLS's Cl_p̂ and the truth's, on a lateral training flight."""
    settings = offline_settings(folder / of.VEHICLE_FILE)
    samples, perfect = of.training_samples(paths['train'], settings, SHORT.group('lateral'))
    gust = roll_gust_bias(samples)
    assert gust is not None
    share, sigma_w = gust.share, gust.vertical_gust_std
    # The truth's inputs are air-relative (no gust inputs: they are zero there).
    keep = tuple(n for n in samples.input_names if not n.endswith('_gust_hat'))
    roll = samples.coefficient_names.index('Cl')
    ols = OlsModel.fit(samples).theta[roll, 1 + samples.input_names.index('p_hat')]
    truth = OlsModel.fit(perfect.select(keep)).theta[roll, 1 + keep.index('p_hat')]
    return share, sigma_w, ols, truth


def test_the_roll_gusts_attenuation_is_predicted_where_the_airframe_feels_it(tmp_path,
                                                                           pa28_folder, capsys):
    # T37's damping tables use the air-relative roll rate: least squares on the gyro's p̂
    # comes out 70 % low (measured on this 40 s flight), and the measured vertical gust with
    # Cl's residual predicts 0.70. The prediction rests on the Dryden roll spectrum and a
    # first-order roll mode, and is the largest attenuation the residual has room for: on the
    # study's 100 s flights 737 0.58 and T37 0.61 against 0.61, A4 0.33 against 0.44, c310
    # the cap 0.9 against 0.99 (docs/results.md). 0.1 of f covers T37 with margin; without the
    # term f is 0.
    paths = of.fly_flights('T37', tmp_path, replace(SHORT, aircraft=('T37',)))
    share, sigma_w, ols, truth = _roll_damping(paths, tmp_path)
    assert sigma_w > 2.0                          # moderate turbulence, measured
    assert abs(share - (1.0 - ols / truth)) < 0.1, (share, ols, truth)
    # fit says so, and its σ flags the slope rather than reporting it with confidence.
    assert cli.main(['fit', str(paths['train']), '--vehicle', str(tmp_path / of.VEHICLE_FILE),
                     '--axes', 'lateral', '--model', str(tmp_path / 'lateral.pt'),
                     '--ensemble', '1', '--epochs', '50']) == 0
    printed = capsys.readouterr().out
    note = next(x for x in printed.splitlines() if 'predicts a roll gust' in x)
    # The lateral axis set has no r_gust_hat: fit names it (moderate turbulence gives 0.99-2.20
    # of r_hat's spread on the study's flights; the hint's threshold is 0.75, calm air's sensor
    # noise at most 0.32). On the calm flight
    # neither the hint nor the roll gust appears.
    assert 'unless sampler.inputs lists r_gust_hat' in printed
    assert cli.main(['fit', str(paths['calm']), '--vehicle', str(tmp_path / of.VEHICLE_FILE),
                     '--axes', 'lateral', '--model', str(tmp_path / 'calm.pt'),
                     '--ensemble', '1', '--epochs', '50', '--correct-roll-gust']) == 0
    calm = capsys.readouterr().out
    assert "the air's own rotation" not in calm and 'predicts a roll gust' not in calm
    assert 'no roll-gust correction: this flight predicts no roll gust' in calm
    line = next(x for x in printed.splitlines() if x.strip().startswith('Cl/p_hat'))
    assert line.endswith('not identifiable'), line
    # Asked to correct, fit moves the slopes by the predicted shift: Cl_p̂ within 25 % of the
    # truth (issue 16's turbulent bar; measured -0.454 against -0.443), from OLS's 70 % low.
    corrected = tmp_path / 'corrected.pt'
    assert cli.main(['fit', str(paths['train']), '--vehicle', str(tmp_path / of.VEHICLE_FILE),
                     '--axes', 'lateral', '--model', str(corrected), '--ensemble', '1',
                     '--epochs', '50', '--correct-roll-gust']) == 0
    printed_corrected = capsys.readouterr().out
    assert 'the slopes are corrected for it' in printed_corrected
    moved = next(x for x in printed_corrected.splitlines() if 'roll-gust correction' in x)
    assert 'Cl/p_hat' in moved, moved
    # The slope check compares the fit with least squares before either is corrected: the
    # corrected slopes raise no disagreement of their own.
    assert 'WARNING Cl/p_hat' not in printed_corrected
    model = load_model(corrected)
    p = model.input_names.index('p_hat')
    slope = model.evaluate_one(model.config.input_scaler.mean)[1][
        model.output_names.index('Cl'), p]
    assert abs(slope / truth - 1.0) < 0.25, (slope, truth)
    # inspect gives the same prediction before any fit (the lateral axes set in the file).
    lateral = tmp_path / 'lateral.yaml'
    lateral.write_text((tmp_path / of.VEHICLE_FILE).read_text()
                       + '    sampler:\n      axes: lateral\n')
    assert cli.main(['inspect', str(paths['train']), '--vehicle', str(lateral),
                     '--out', str(tmp_path / 'quality')]) == 0
    # The same samples and measure as fit's: the same line. Over the axis set's inputs (no
    # gust inputs) least squares is 0.66 low (measured), and the prediction 0.67.
    assert note.split('fit: ')[1] in capsys.readouterr().out
    report = json.loads((tmp_path / 'quality' / 'quality.json').read_text())
    assert abs(report['roll_gust_share'] - 0.66) < 0.1
    # The axis set's samples: without the gust inputs, whose lags drop each run's first 0.4 s.
    group = SHORT.group('lateral')
    plain = replace(group, inputs=tuple(n for n in group.inputs if not n.endswith('_gust_hat')))
    samples = of.training_samples(paths['train'], offline_settings(tmp_path / of.VEHICLE_FILE),
                                  plain)[0]
    assert report['vertical_gust_std'] == pytest.approx(
        roll_gust_bias(samples).vertical_gust_std, rel=1e-12)
    # pa28's tables use the inertial rate, so its roll rate does not follow the predicted
    # gust (the attenuation it would cause is far above 1 even at the estimate's damping):
    # the flight contradicts the prediction and the term is dropped; its OLS Cl_p̂ is right
    # (-0.47 against JSBSim's -0.47).
    share, sigma_w, ols, _ = _roll_damping(of.fly_flights('pa28', pa28_folder, SHORT),
                                           pa28_folder)
    assert sigma_w > 2.0 and share == 0.0
    assert abs(ols + 0.47) < 0.05
