"""What the benchmarks run on: the shipped flights, their samples and a model trained on them.

The training flight is ``baseline_noisy`` and the validation flight ``validation_noisy`` (realistic
sensor noise, calm air), read from the shipped ``bags/`` folder; when a bag is not there it is
simulated into the benchmark folder with the shipped scenario (same manoeuvres and seed). Training
samples are taken as the ``sampler`` node takes them (its section of the parameter file, centred
differentiator); replay and the estimator use the ``estimator`` section. The model is trained on
the training flight with ``training`` settings, one torch thread, and saved as a checkpoint for
the replay command and the estimator node.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from aero_sysid.identification.checkpoint import save_model
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.training import fit_model, TrainingConfig, TrainingReport
from aero_sysid.sampling.sampler import sample_bag, SamplerConfig
from aero_sysid.sampling.samples import SampleSet
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.studies.truth import read_truth

TRAINING_FLIGHT = 'baseline_noisy'
VALIDATION_FLIGHT = 'validation_noisy'
Log = Callable[[str], None]


@dataclass(frozen=True)
class Workload:
    """Bags, samples, truth and the trained model every benchmark shares.

    ``validation_truth`` (N_val, n_out): the simulator's true coefficients at the validation
    samples' stamps, in ``validation.coefficient_names`` order.
    """

    vehicle_file: Path
    vehicle: Vehicle
    training_bag: Path
    validation_bag: Path
    bag_source: str
    sampler_config: SamplerConfig
    estimator_config: SamplerConfig
    training_config: TrainingConfig
    training: SampleSet
    validation: SampleSet
    validation_truth: np.ndarray
    model: AeroModel
    model_file: Path
    report: TrainingReport


def node_configuration(vehicle_file: Path, node: str,
                       with_coefficients: bool) -> tuple[Vehicle, SamplerConfig]:
    """The vehicle and sampler settings the node called ``node`` reads from the parameter file."""
    from aero_sysid.parameters import (
        node_values,
        sampler_config_from,
        SAMPLER_SPECS,
        TRAINING_SAMPLER_SPECS,
        vehicle_from,
        VEHICLE_SPECS,
    )

    specs = TRAINING_SAMPLER_SPECS if node == 'sampler' else SAMPLER_SPECS
    values = node_values(vehicle_file, node, VEHICLE_SPECS + specs)
    return vehicle_from(values), sampler_config_from(values, with_coefficients=with_coefficients)


def flight_bag(name: str, bags_dir: Path, work: Path, vehicle: Vehicle) -> tuple[Path, str]:
    """The shipped bag ``bags_dir/name``, or the same flight simulated into ``work/bags``."""
    shipped = bags_dir / name
    if (shipped / 'metadata.yaml').exists():
        return shipped, 'shipped'
    simulated = work / 'bags' / name
    if not (simulated / 'metadata.yaml').exists():
        from aero_sysid.sim.bag_export import write_bag
        from aero_sysid.sim.scenarios import scenario

        write_bag(scenario(name).fly(vehicle), simulated, overwrite=True)
    return simulated, 'simulated'


def truth_at(bag: Path, samples: SampleSet) -> np.ndarray:
    """True coefficients (N, n_out) of a simulator bag at the samples' stamps."""
    truth = read_truth(bag, topics=('truth/coefficients',))['truth/coefficients']
    index = truth.index_at(samples.stamps)
    if (index < 0).any():
        raise ValueError(f'{bag}: {int((index < 0).sum())} samples have no truth at their stamp')
    return np.stack([truth.get(name)[index] for name in samples.coefficient_names], axis=1)


def prepare(vehicle_file: Path, bags_dir: Path, work: Path, training: TrainingConfig,
            log: Log) -> Workload:
    """Find or simulate the flights, sample them, train and save the model in ``work``."""
    work.mkdir(parents=True, exist_ok=True)
    vehicle, sampler_config = node_configuration(vehicle_file, 'sampler', True)
    _, estimator_config = node_configuration(vehicle_file, 'estimator', False)
    bags = {}
    for name in (TRAINING_FLIGHT, VALIDATION_FLIGHT):
        bags[name] = flight_bag(name, bags_dir, work, vehicle)
        log(f'{name}: {bags[name][1]} bag {bags[name][0]}')
    train_bag, val_bag = bags[TRAINING_FLIGHT][0], bags[VALIDATION_FLIGHT][0]
    train_samples = sample_bag(train_bag, vehicle, sampler_config)
    val_samples = sample_bag(val_bag, vehicle, sampler_config)
    log(f'training model on {len(train_samples)} samples')
    model, report = fit_model(train_samples, training)
    model_file = work / 'model.pt'
    save_model(model, model_file)
    source = ', '.join(sorted({src for _, src in bags.values()}))
    return Workload(vehicle_file, vehicle, train_bag, val_bag, source, sampler_config,
                    estimator_config, training, train_samples, val_samples,
                    truth_at(val_bag, val_samples), model, model_file, report)
