"""Lecture 07's claims, measured by the seeded experiments (vatutor.experiments.lecture07).

Each fixture runs one experiment once; each test checks the direction of one claim. The notebook
prints the same numbers.
"""
import pytest
import torch

from vatutor.experiments import lecture07 as L


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def gdna():
    return L.gdna_experiment(seed=0, progress=False)


@pytest.fixture(scope="module")
def detail(gdna):
    return L.detail_experiment(seed=0, field=gdna["fields"]["warp"], progress=False)["table"]


@pytest.fixture(scope="module")
def smplicit():
    return L.smplicit_experiment(seed=0, progress=False)


@pytest.fixture(scope="module")
def sampling_seeds():
    return L.sampling_over_seeds(seeds=(0, 1, 2, 3, 4), progress=False)  # about 36 CPU s


@pytest.fixture(scope="module")
def cut_seeds():
    return L.cut_networks_over_seeds(seeds=(0, 1, 2), progress=False)  # about 110 CPU s


@pytest.fixture(scope="module")
def silhouette_seeds():
    return L.silhouette_fit_over_seeds(seeds=(0, 1, 2, 3, 4), progress=False)  # about 85 CPU s


def test_claim1_ood_poses_as_good_as_in_distribution(gdna):
    t = gdna["table"]
    assert t["iou_test_ood"] >= t["iou_test_in"] - 0.03, t


def test_claim2_the_warp_represents_an_unseen_body_shape_better(gdna):
    t = gdna["table"]
    assert t["iou_new_shape_warp"] > t["iou_new_shape_no_warp"] + 0.05, t


@pytest.mark.xfail(reason="within the noise over seeds: the mean code's Chamfer-L1 minus the closest sample's, "
                          "averaged over the two held-out outfits, seeds 0-4: 0.58, 0.50, 0.18, 0.25, -0.26 mm "
                          "(samples 2.84/2.57/2.56/2.35/2.71 cm, mean code 2.90/2.62/2.57/2.37/2.69 cm): mean "
                          "0.25 +- 0.33 mm (sd), 1.7 standard errors, short of the 2 this test asks for (without "
                          "the AVX2 pin 0.22 +- 0.29 mm, 1.7; recorded earlier 0.23 +- 0.23 mm, 2.2, and with a "
                          "general 4x4 inverse of the bone transforms, a 7th-digit change, 0.20 +- 0.30 mm, 1.5): "
                          "which side of 2 it lands on is rounding", strict=False)
def test_claim3_samples_come_closer_than_the_mean_beyond_noise_over_seeds(sampling_seeds):
    d = torch.tensor(sampling_seeds["difference_cm"])
    assert d.mean() > 2 * d.std() / len(d) ** 0.5, sampling_seeds


def test_claim4_gan_detail_is_sharp_and_varied_l1_is_smooth_but_more_accurate(detail):
    l1, gan = detail["l1"], detail["gan"]
    assert gan["hf"] > 0.5 * gan["hf_truth"] and l1["hf"] < 0.1 * l1["hf_truth"], detail
    assert gan["variation_mm"] > 2 * l1["variation_mm"], detail
    assert l1["normal_error_deg"] < gan["normal_error_deg"], detail


def test_smplicit_the_per_cut_baseline_is_converged(cut_seeds):
    # 800 steps per network (200 left it at 8.8 cm, seed 0): a fair baseline reconstructs its garments
    assert all(cd < 2.0 for cd in cut_seeds["per_cut_cd_cm"]), cut_seeds


@pytest.mark.xfail(reason="within the noise of three seeds, its direction flips with rounding, once the per-cut "
                          "networks are converged (800 steps of 512 samples each): Chamfer-L1 one network / per "
                          "cut, seeds 0-2: 1.33/1.32, 1.61/1.29, 1.32/1.77 cm (means 1.42/1.46), F@1cm "
                          "0.410/0.444, 0.426/0.468, 0.429/0.324 (means 0.422/0.412): holds, with the AVX2 pin of "
                          "import vatutor; without it, on an AVX-512 machine: 1.27/1.25, 1.26/1.29, 1.77/1.29 cm "
                          "(means 1.43/1.27), F@1cm means 0.404/0.461: fails. One run in three is 3-5 mm worse, "
                          "on either side (with 200 steps per cut, not converged, the per-cut networks were at "
                          "8.8 cm, seed 0, an earlier measurement)", strict=False)
def test_smplicit_one_network_for_all_cuts_is_no_worse_than_one_per_cut_over_seeds(cut_seeds):
    mean = lambda key: sum(cut_seeds[key]) / len(cut_seeds[key])  # noqa: E731
    assert mean("one_cd_cm") <= mean("per_cut_cd_cm") and mean("one_f1") >= mean("per_cut_f1"), cut_seeds


def test_smplicit_interpolating_z_cut_lengthens_the_sleeve_monotonically(smplicit):
    lengths = [length for _, length in smplicit["sleeve"]]
    assert all(b > a for a, b in zip(lengths, lengths[1:])), lengths
    truth = dict(smplicit["true_sleeve"])
    assert abs(lengths[0] - truth["sleeveless"]) < 0.05 and abs(lengths[-1] - truth["long"]) < 0.05, (lengths, truth)


def test_smplicit_z_style_changes_the_offset_more_than_the_cut(smplicit):
    offsets = [off for _, off, _ in smplicit["style"]]
    sleeves = [s for _, _, s in smplicit["style"]]
    cut_range = max(length for _, length in smplicit["sleeve"]) - min(length for _, length in smplicit["sleeve"])
    assert offsets[-1] > offsets[0] + 0.01, offsets                       # looser: farther from the body
    assert max(sleeves) - min(sleeves) < 0.5 * cut_range, (sleeves, cut_range)


@pytest.mark.xfail(reason="does not hold over seeds: fitted codes vs mean codes, Chamfer-L1 averaged over the "
                          "two held-out garments, seeds 0-4: 2.78/2.24, 2.56/2.42, 3.29/2.32, 5.03/2.32, "
                          "3.10/2.65 cm (mean 3.35 vs 2.39 cm); the fit is worse than the mean codes in all 5 "
                          "seeds (without the AVX2 pin, on an AVX-512 machine: 1.93/2.25, 2.73/2.36, 3.88/2.93, "
                          "6.63/2.38, 2.82/2.34, mean 3.60 vs 2.45 cm, worse in 4 of 5; with the textbook dense "
                          "lbs, sparse=False, unpinned: 2.15/2.24, 1.90/2.35, 5.93/2.74, 5.56/2.65, 2.87/2.36, "
                          "mean 3.68 vs 2.47 cm, worse in 3 of 5): the fitted codes' error ranges from 1.9 to 6.6 "
                          "cm between runs, the mean codes' from 2.2 to 2.9 cm", strict=False)
def test_smplicit_silhouette_fit_beats_the_mean_code_over_seeds(silhouette_seeds):
    m = silhouette_seeds["mean"]
    assert m["fit_cd_cm"] < m["mean_code_cd_cm"], silhouette_seeds


@pytest.mark.xfail(reason="does not hold at this scale: fitted codes 2.78 cm Chamfer-L1 vs nearest training "
                          "garment 1.71 cm (mean codes 2.24 cm), seed 0 (the nearest garment is closest in all "
                          "five seeds of silhouette_fit_over_seeds); 10 training garments on a 4 x 3 grid leave "
                          "each held-out garment a neighbour one attribute away, and two 3.5 cm silhouettes do "
                          "not resolve finer", strict=False)
def test_smplicit_silhouette_fit_beats_the_nearest_training_garment(smplicit):
    t = smplicit["table"]
    assert t["fit_cd_cm"] < t["nearest_train_cd_cm"], t
