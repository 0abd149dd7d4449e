"""The synthetic population: reproducible patients within the issue's ranges, and a person
whose logs are what it ate short of its under-report."""

import numpy as np

from app.core import population


def test_patients_are_reproducible_and_independent_of_n() -> None:
    assert population.draw(5, seed=3)[:3] == population.draw(3, seed=3)
    assert population.draw(3, seed=3) != population.draw(3, seed=4)


def test_patients_are_drawn_within_the_issues_ranges() -> None:
    patients = population.draw(200, seed=1)
    under = np.array([p.under_report for p in patients])
    assert under.min() >= 0.0
    assert under.max() <= 0.35
    assert under.max() - under.min() > 0.3
    scale = np.array([p.scale_sd for p in patients])
    assert scale.min() >= 0.3
    assert scale.max() <= 0.6
    assert all(p.missing_intake == 0.25 and p.missing_weight == 0.10 for p in patients)
    assert all(0 < p.fat < p.weight for p in patients)


def test_a_person_logs_what_it_ate_short_of_its_under_report() -> None:
    patient = population.draw(1, seed=2)[0]
    for plant in ("paper", "hall"):
        person = population.Person(patient, plant)  # type: ignore[arg-type]
        weighed, dxa = 0, []
        for day in range(181):
            w, fat = person.morning(day)
            weighed += w is not None
            if fat is not None:
                dxa.append(day)
            person.live(2000.0, 3.0)
        assert dxa == [90, 180]
        assert 140 < weighed < 181
        logged = [(e, g) for e, g in zip(person.eaten, person.logged, strict=True) if g]
        assert 100 < len(logged) < 170
        share = np.mean([g / e for e, g in logged])
        assert abs(share - (1 - patient.under_report)) < 0.02
        assert abs(person.true_bias(100) - patient.under_report * np.mean(person.eaten)) < 150


def test_both_plants_start_from_the_same_body_whose_ecf_share_varies() -> None:
    shares = []
    for patient in population.draw(20, seed=4):
        paper = population.Person(patient, "paper").x
        hall = population.Person(patient, "hall").x
        np.testing.assert_allclose(paper, hall, rtol=1e-12)
        assert abs(sum(paper) - patient.weight) < 1e-9
        shares.append(paper[2] / (paper[1] + paper[2]))
    # not the fixed 25/70 an estimator derives: people differ
    assert np.std(shares) > 0.01
    assert abs(np.mean(shares) - 25.0 / 70.0) < 0.05
