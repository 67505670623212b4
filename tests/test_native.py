"""The native grid-field renderer (nerfloc_core/render/native): renders and trial outcomes equal to the
torch path's at every vector width it has (AVX-512, AVX2, SSE builds), each ray's colour bitwise the
same in any order of the rays, the choice of path from a
measurement (faked here), NERFLOC_NATIVE's spellings, its private and verified build cache, the
binding's struct checked against the kernel's, and the torch path wherever it does not run (no
compiler, sizes beyond its own, off, gradients, a drifted struct)."""

from __future__ import annotations

import json
import os
import platform
import stat
import subprocess
from pathlib import Path

import pytest
import torch

from nerfloc_core.render import backend, native
from nerfloc_core.render.backend import grid_rgb_sigma_fn, native_arrays, render_backend
from nerfloc_core.render.compositing import render_samples
from nerfloc_core.fields.grid import GridField
from nerfloc_core.localise import TrialConfig, run_trial
from nerfloc_core.render.native import grid_render
from nerfloc_core.render.rays import image_pixels
from nerfloc_core.render.renderer import render_pixels
from tests.test_occupancy import COLOUR_TOLERANCE, scene, without_skipping  # noqa: F401 (scene: the fixture)

pytestmark = pytest.mark.skipif(grid_render.loaded() is None,
                                reason="the native kernel cannot be built here: the torch path runs")
X86 = platform.machine() in ("x86_64", "AMD64")
# every vector width of the kernel this CPU can run: 16 lanes (AVX-512), 8 (AVX2), 4 (SSE)
MARCHES = ["native", "x86-64-v3", "x86-64-v2"] if X86 else ["native"]


@pytest.fixture(autouse=True)
def kernel_on(monkeypatch):
    """The kernel runs in these tests wherever it builds (the choice under auto is tested apart)."""
    monkeypatch.setenv(native.NATIVE_ENV, "on")


@pytest.fixture(autouse=True)
def fresh_backends():
    """Each test chooses its backends afresh (the choice holds the loaded kernel)."""
    backend.choose_backend.cache_clear()
    yield
    backend.choose_backend.cache_clear()


@pytest.fixture
def march(request, monkeypatch):
    """The kernel built for ``-march=<param>`` (cleared before and after)."""
    monkeypatch.setenv(native.MARCH_ENV, request.param)
    native.library.cache_clear()
    yield request.param
    native.library.cache_clear()


@pytest.fixture
def private_cache(monkeypatch, tmp_path):
    """An empty private cache folder, and no cached libraries or choices in this process."""
    folder = tmp_path / "cache"
    monkeypatch.setenv(native.CACHE_ENV, str(folder))
    native.library.cache_clear()
    native.auto_choice.cache_clear()
    yield folder
    native.library.cache_clear()
    native.auto_choice.cache_clear()


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread, as trials run: with two, MKL's products (the per-ray direction terms)
    can round differently from run to run, which these random fields amplify to 1e-4."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def torch_path(monkeypatch):
    monkeypatch.setenv(native.NATIVE_ENV, "off")


def rendered(field, origins, directions, view_dirs, depths, white_background):
    """The native kernel's colours and evaluated samples of rays, or None where the field's
    backend renders them with torch (not chosen, gradients on, sizes beyond the kernel's)."""
    kernel = render_backend(field, "cpu").kernel
    if kernel is None or torch.is_grad_enabled():
        return None
    return grid_render.render_rays(*native_arrays(field, view_dirs), origins, directions, depths, white_background,
                                   function=kernel)


def torch_rendered(field, origins, directions, view_dirs, depths, white_background):
    """The torch backend's colours and evaluated samples of the same rays."""
    return render_samples(grid_rgb_sigma_fn(field), origins, directions, view_dirs, depths, white_background,
                          field.occupancy_grid())


def random_field(n_features=12, hidden=32, resolution=(9, 7, 11), seed=0) -> GridField:
    """A GridField with random grids and MLP: densities around min_sigma, so that some samples
    are empty and some opaque."""
    generator = torch.Generator().manual_seed(seed)
    field = GridField([-1.0, -0.8, -1.2], [1.1, 0.9, 1.0], resolution, n_features=n_features, hidden=hidden)
    with torch.no_grad():
        field.density.copy_(torch.randn(field.density.shape, generator=generator) * 3.0 - 4.0)
        field.features.copy_(torch.randn(field.features.shape, generator=generator))
        for layer in (field.colour_mlp[0], field.colour_mlp[2], field.colour_mlp[4]):
            layer.weight.copy_(torch.randn(layer.weight.shape, generator=generator) * 0.5)
            layer.bias.copy_(torch.randn(layer.bias.shape, generator=generator) * 0.1)
    return field


def random_rays(n_rays, n_pts, seed=1):
    """origins, directions (n_rays, 3) through the field's box, view directions, depths (n_rays, n_pts)."""
    generator = torch.Generator().manual_seed(seed)
    origins = torch.randn(n_rays, 3, generator=generator) * 0.3 - torch.tensor([0.0, 0.0, 2.0])
    directions = torch.randn(n_rays, 3, generator=generator) * 0.3 + torch.tensor([0.0, 0.0, 1.0])
    depths = torch.linspace(1.0, 3.5, n_pts).expand(n_rays, n_pts).contiguous()
    return origins, directions, directions / directions.norm(dim=-1, keepdim=True), depths


@pytest.mark.parametrize("march", MARCHES, indirect=True)
@pytest.mark.parametrize("n_pts", [16, 24, 7])
@pytest.mark.parametrize("white_background", [True, False])
def test_native_rays_match_the_torch_path(n_pts, white_background, march):
    field = random_field()
    origins, directions, view_dirs, depths = random_rays(300, n_pts)
    with torch.no_grad():
        colours, evaluated = rendered(field, origins, directions, view_dirs, depths, white_background)
        expected, expected_evaluated = torch_rendered(field, origins, directions, view_dirs, depths, white_background)
    assert (colours - expected).abs().max() <= COLOUR_TOLERANCE
    assert colours.std() > 0.05  # (a render with structure, not a background)
    assert evaluated.sum() == pytest.approx(int(expected_evaluated.sum()), rel=1e-3)


@pytest.mark.parametrize("march", MARCHES, indirect=True)
@pytest.mark.parametrize("n_pts", [16, 7])
def test_a_rays_colour_does_not_depend_on_the_order_of_the_rays(n_pts, march):
    """The kernel renders rays in its own (Morton) order and colours hits of several rays in one
    vector: each ray's colour and evaluated samples are bitwise the same in any order of the rays,
    and alone (the same direction terms given: torch's products for them may round otherwise)."""
    field = random_field()
    origins, directions, view_dirs, depths = random_rays(300, n_pts)
    kernel = render_backend(field, "cpu").kernel
    *arrays, ray_terms = native_arrays(field, view_dirs)

    def render(rays):
        return grid_render.render_rays(*arrays, ray_terms[rays], origins[rays], directions[rays], depths[rays], True,
                                       function=kernel)

    with torch.no_grad():
        colours, evaluated = render(torch.arange(300))
        shuffle = torch.randperm(300, generator=torch.Generator().manual_seed(2))
        shuffled, shuffled_evaluated = render(shuffle)
        alone = {i: render(torch.tensor([i])) for i in range(0, 300, 37)}
    assert torch.equal(shuffled, colours[shuffle]) and torch.equal(shuffled_evaluated, evaluated[shuffle])
    assert all(torch.equal(colour, colours[i:i + 1]) and int(count) == evaluated[i] for i, (colour, count) in alone.items())
    assert colours.std() > 0.05


@pytest.mark.parametrize("march", MARCHES, indirect=True)
def test_the_kernels_vector_exp_and_log1p_are_libms_bit_for_bit(march, tmp_path):
    """exp_lanes, log1p_lanes, softplus_lanes and sigmoid_lanes against the scalar libm calls they
    replace, on every 4,099th float (about a million inputs each, every exponent; the benchmark
    checks every float), at each vector width, as the project builds the kernel."""
    program = tmp_path / "vector_math"
    source = Path(__file__).resolve().parents[1]
    flags = [f for f in native.flags() if f not in ("-shared", "-fPIC")]
    subprocess.run([os.environ.get("CC", "cc"), *flags, "-include",
                    str(source / "nerfloc_core" / "render" / "native" / "grid_render.c"),
                    str(source / "benchmarks" / "vector_math.c"), "-o", str(program), "-lm"], check=True)
    done = subprocess.run([str(program), "4099"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    counts = [line.split(" differ")[0].split()[-3:] for line in done.stdout.splitlines() if " differ" in line]
    assert len(counts) == 4 and all(c[0] == "0" and int(c[2]) > 1_000_000 for c in counts), done.stdout


@pytest.mark.parametrize("skipping", [True, False], ids=["skipping", "dense"])
def test_native_renders_and_localises_as_the_torch_path(scene, skipping, monkeypatch):
    """Procedural scenes baked into grid fields: colours within COLOUR_TOLERANCE, the same
    evaluated samples (to 0.1 %: the torch path's ray-box test rounds otherwise), the same trial."""
    dataset, field = scene
    if not skipping:
        without_skipping(monkeypatch)
    poses, pixels = dataset.poses["train"][:6], image_pixels(dataset.camera)[::7]
    config = TrialConfig(dataset=dataset.name, sampler="MSERrand", mode="pixel", n_poses=12, n_pixels=90, n_pts=16,
                         iterations=6, seed=1)
    with torch.no_grad():
        fused = render_pixels(field, dataset.camera, poses, pixels, n_pts=32), run_trial(config, field, dataset)
        torch_path(monkeypatch)
        reference = render_pixels(field, dataset.camera, poses, pixels, n_pts=32), run_trial(config, field, dataset)
    (fused_render, fused_trial), (torch_render, torch_trial) = fused, reference
    assert (fused_render.rgb - torch_render.rgb).abs().max() <= COLOUR_TOLERANCE
    assert fused_render.points_evaluated == pytest.approx(torch_render.points_evaluated, rel=1e-3)
    if not skipping:
        assert fused_render.points_evaluated == fused_render.points_queried
    assert fused_trial.error_pct == pytest.approx(torch_trial.error_pct, abs=1e-6)
    assert fused_trial.pixels == torch_trial.pixels


def test_fields_beyond_the_kernels_sizes_take_the_torch_path():
    origins, directions, view_dirs, depths = random_rays(50, 16)
    with torch.no_grad():
        assert rendered(random_field(hidden=30), origins, directions, view_dirs, depths, True) is None  # not a multiple of 4
        assert rendered(random_field(n_features=16), origins, directions, view_dirs, depths, True) is None  # 17 > 16
        assert rendered(random_field(n_features=5, hidden=8), origins, directions, view_dirs, depths, True) is not None


def test_gradients_and_the_setting_turn_it_off(monkeypatch):
    field = random_field()
    rays = random_rays(20, 16)
    assert rendered(field, *rays, True) is None  # gradients on: training renders through autograd
    with torch.no_grad():
        monkeypatch.setenv("NERFLOC_NATIVE", "off")
        assert rendered(field, *rays, True) is None
        monkeypatch.setenv("NERFLOC_NATIVE", "on")
        assert rendered(field, *rays, True) is not None
        monkeypatch.setenv("NERFLOC_NATIVE", "maybe")
        with pytest.raises(ValueError, match=r"\$NERFLOC_NATIVE must be on, off or auto .*got 'maybe'"):
            rendered(field, *rays, True)


def test_without_a_compiler_it_warns_once_and_the_torch_path_renders(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path / "cache"))
    native.library.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="native kernel grid_render: no C compiler .*no-such-compiler"):
            assert backend.native_kernel("on") is None
        field = random_field()
        origins, directions, view_dirs, depths = random_rays(40, 16)
        with torch.no_grad():
            assert rendered(field, origins, directions, view_dirs, depths, True) is None  # no second warning
    finally:
        native.library.cache_clear()


def test_a_compile_error_says_what_the_compiler_said(monkeypatch, tmp_path):
    source = tmp_path / "broken.c"
    source.write_text("int f(void) { return undefined_name; }\n")
    monkeypatch.setattr(native, "SOURCE_DIR", tmp_path)
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path / "cache"))
    with pytest.raises(RuntimeError, match="(?s)failed on broken.c: .*undefined_name"):
        native.build("broken")
    assert list((tmp_path / "cache").iterdir()) == []  # nothing half-written left behind


def test_builds_are_cached_by_source(monkeypatch, tmp_path):
    monkeypatch.setattr(native, "SOURCE_DIR", tmp_path)
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path / "cache"))
    (tmp_path / "k.c").write_text("int k(void) { return 1; }\n")
    first = native.build("k")
    stamp = first.stat().st_mtime_ns
    assert native.build("k") == first and first.stat().st_mtime_ns == stamp  # not rebuilt
    (tmp_path / "k.c").write_text("int k(void) { return 2; }\n")
    second = native.build("k")
    assert second != first and second.exists()


def test_a_point_that_is_not_a_number_is_no_hit_and_no_crash():
    field = random_field()
    origins, directions, view_dirs, depths = random_rays(4, 16)
    origins[1] = float("nan")
    directions[2, 0] = float("inf")
    with torch.no_grad():
        colours, evaluated = rendered(field, origins, directions, view_dirs, depths, True)
    assert torch.equal(colours[1], torch.ones(3))  # nothing hit: the white background
    assert torch.isfinite(colours).all()


def test_a_double_precision_field_takes_the_torch_path():
    field = random_field().double()
    origins, directions, view_dirs, depths = (t.double() for t in random_rays(10, 16))
    with torch.no_grad():
        assert rendered(field, origins, directions, view_dirs, depths, True) is None


@pytest.mark.parametrize("raw, value", [("on", "on"), (" ON ", "on"), ("1", "on"), ("True", "on"), ("yes", "on"),
                                        ("off", "off"), ("0", "off"), ("FALSE", "off"), (" no", "off"),
                                        ("auto", "auto"), ("Auto ", "auto"), ("", "auto"), (None, "auto")])
def test_the_setting_reads_on_off_auto_and_booleans(raw, value, monkeypatch):
    if raw is None:
        monkeypatch.delenv(native.NATIVE_ENV, raising=False)
    else:
        monkeypatch.setenv(native.NATIVE_ENV, raw)
    assert native.setting() == value


@pytest.mark.parametrize("raw", ["maybe", "2", "o n", "enabled"])
def test_any_other_setting_is_refused_naming_the_variable(raw, monkeypatch):
    monkeypatch.setenv(native.NATIVE_ENV, raw)
    with pytest.raises(ValueError, match=rf"\$NERFLOC_NATIVE must be on, off or auto .*got '{raw}'"):
        native.setting()


def test_the_rule_takes_native_only_where_it_measured_faster():
    assert native.prefer_native(0.5, 1.0) and not native.prefer_native(1.0, 0.5)
    assert not native.prefer_native(1.0, 1.0)  # a tie: the torch path, the reference


def test_auto_follows_the_measurement_made_once_and_cached_beside_the_library(private_cache, monkeypatch):
    monkeypatch.setenv(native.NATIVE_ENV, "auto")
    calls = []

    def slower():  # fake timings: native 2 s, torch 1 s
        calls.append(1)
        return 2.0, 1.0

    assert native.use_native("grid_render", slower) is False and len(calls) == 1
    record = json.loads(next(private_cache.glob("grid_render-*.choice.json")).read_text())
    assert record["native"] is False and record["native_seconds"] == 2.0 and record["torch"] == torch.__version__
    native.auto_choice.cache_clear()  # a new process: the record is read, nothing measured
    assert native.use_native("grid_render", slower) is False and len(calls) == 1
    monkeypatch.setenv(native.NATIVE_ENV, "on")  # the setting overrides the measurement
    assert native.use_native("grid_render", slower) is True
    monkeypatch.setenv(native.NATIVE_ENV, "off")
    assert native.use_native("grid_render", lambda: (0.1, 1.0)) is False


def test_a_record_from_another_torch_or_unreadable_is_measured_again(private_cache, monkeypatch):
    native.measured_choice("grid_render", lambda: (2.0, 1.0))
    path = next(private_cache.glob("grid_render-*.choice.json"))
    path.write_text(json.dumps({"native": False, "torch": "0.0"}))
    assert native.measured_choice("grid_render", lambda: (1.0, 2.0))["native"] is True
    path.write_text("{not json")
    assert native.measured_choice("grid_render", lambda: (2.0, 1.0))["native"] is False


def test_under_auto_a_kernel_measured_slower_leaves_the_torch_path(private_cache, monkeypatch):
    monkeypatch.setenv(native.NATIVE_ENV, "auto")
    monkeypatch.setattr(backend, "measure", lambda: (2.0, 1.0))
    field = random_field()
    with torch.no_grad():
        assert rendered(field, *random_rays(20, 16), True) is None
        native.auto_choice.cache_clear()  # a new process: measured again, the backend chosen again
        backend.choose_backend.cache_clear()
        next(private_cache.glob("grid_render-*.choice.json")).unlink()
        monkeypatch.setattr(backend, "measure", lambda: (1.0, 2.0))
        assert rendered(field, *random_rays(20, 16), True) is not None


def test_the_real_measurement_times_both_paths(private_cache):
    native_seconds, torch_seconds = backend.measure(rounds=1)
    assert 0 < native_seconds < 5 and 0 < torch_seconds < 5


def test_the_march_is_part_of_the_key_and_checked(private_cache, monkeypatch):
    keys = set()
    for value in ("native", "x86-64-v3"):
        monkeypatch.setenv(native.MARCH_ENV, value)
        keys.add(native.build_key("grid_render"))
        assert f"-march={value}" in native.flags()
    assert len(keys) == 2
    monkeypatch.setenv(native.MARCH_ENV, "native -o /tmp/x")
    with pytest.raises(ValueError, match=r"\$NERFLOC_NATIVE_MARCH must be a -march name"):
        native.flags()


def test_the_cache_is_made_private(private_cache):
    assert native.cache_dir() == private_cache
    assert stat.S_IMODE(private_cache.stat().st_mode) == 0o700 and private_cache.stat().st_uid == os.getuid()
    private_cache.chmod(0o755)  # an older cache: tightened, not refused (no one else could write it)
    assert native.cache_dir() == private_cache and stat.S_IMODE(private_cache.stat().st_mode) == 0o700


@pytest.mark.parametrize("mode", [0o770, 0o777, 0o1777], ids=["770", "777", "1777"])
def test_a_cache_others_can_write_is_refused_for_a_fresh_private_one(private_cache, mode):
    private_cache.mkdir()
    private_cache.chmod(mode)
    with pytest.warns(RuntimeWarning, match=r"refused: it is writable by group or others .*; building in .* instead"):
        folder = native.cache_dir()
    assert folder != private_cache and stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert folder.name.startswith("nerfloc-native-") and folder.name != f"nerfloc-native-{os.getuid()}"


def test_a_cache_owned_by_another_user_or_a_symlink_is_refused(private_cache, monkeypatch, tmp_path):
    private_cache.mkdir(mode=0o700)
    real_lstat = os.lstat
    stranger = os.getuid() + 4242

    def owned_by_a_stranger(path, *args, **kwargs):
        info = real_lstat(path, *args, **kwargs)
        if os.fspath(path) != os.fspath(private_cache):
            return info
        fields = list(info)
        fields[stat.ST_UID] = stranger
        return os.stat_result(fields)

    monkeypatch.setattr(os, "lstat", owned_by_a_stranger)
    assert native.private_problem(private_cache) == f"is owned by uid {stranger}, not this user (uid {os.getuid()})"
    with pytest.warns(RuntimeWarning, match="refused: it is owned by uid"):
        assert native.cache_dir() != private_cache
    monkeypatch.setattr(os, "lstat", real_lstat)
    link = tmp_path / "link"
    link.symlink_to(private_cache)
    monkeypatch.setenv(native.CACHE_ENV, str(link))
    with pytest.warns(RuntimeWarning, match="refused: it is not a directory"):
        assert native.cache_dir() != link


def test_each_build_records_its_hash_and_a_truncated_library_is_rebuilt_not_loaded(private_cache):
    path = native.build("grid_render")
    sidecar = path.with_name(path.name + ".sha256")
    assert sidecar.read_text().strip() == native.sha256_of(path)
    whole = path.read_bytes()
    path.write_bytes(whole[:4000])  # what crashed every worker with SIGBUS when it was loaded
    assert not native.verified(path)
    assert native.library("grid_render", "render_rays") is not None
    assert path.read_bytes() == whole and native.verified(path)


def test_a_tampered_or_unrecorded_library_is_rebuilt(private_cache):
    path = native.build("grid_render")
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 1
    path.write_bytes(bytes(data))
    assert native.build("grid_render") == path and native.verified(path) and path.read_bytes() != bytes(data)
    path.with_name(path.name + ".sha256").unlink()  # no record: never loaded as it is
    assert not native.verified(path)
    native.build("grid_render")
    assert native.verified(path)


def test_a_library_without_the_symbol_is_rebuilt(private_cache, tmp_path):
    path = native.build("grid_render")
    other = tmp_path / "other.c"
    other.write_text("int something_else(void) { return 1; }\n")
    os.system(f"cc -shared -fPIC -o {path} {other}")
    path.with_name(path.name + ".sha256").write_text(native.sha256_of(path) + "\n")  # even recorded as built
    lib = native.library("grid_render", "render_rays")
    assert lib is not None and hasattr(lib, "render_rays")


def test_a_library_that_never_has_the_symbol_warns_and_the_torch_path_runs(private_cache, monkeypatch, tmp_path):
    (tmp_path / "k.c").write_text("int k(void) { return 1; }\n")
    monkeypatch.setattr(native, "SOURCE_DIR", tmp_path)
    with pytest.warns(RuntimeWarning, match="native kernel k: the library built from k.c has no symbol render_rays"):
        assert native.library("k", "render_rays") is None


def test_the_bindings_layout_is_the_kernels():
    lib = native.library("grid_render", "render_rays")
    assert grid_render.layout_problem(lib, grid_render.GridFieldArgs) is None
    size, members = grid_render.c_layout(lib)
    assert len(members) == 16 and size == grid_render.ctypes.sizeof(grid_render.GridFieldArgs)


def drifted(change: dict) -> type:
    """GridFieldArgs with the members named in ``change`` given other types (None: left out)."""
    fields = [(name, change.get(name, kind)) for name, kind in grid_render.GridFieldArgs._fields_]
    return type("DriftedArgs", (grid_render.ctypes.Structure,), {"_fields_": [f for f in fields if f[1] is not None]})


@pytest.mark.parametrize("change, named", [
    ({"hidden": grid_render.ctypes.c_int32}, r"member 3 is 'hidden' at offset 24 \(8 bytes\) in grid_render.c but "
                                             r"'hidden' at offset 24 \(4 bytes\) in DriftedArgs"),
    ({"low": grid_render._f32 * 2}, r"member 5 is 'low' .* but 'low' at offset 56 \(8 bytes\)"),
    ({"occupied": None}, r"member 10 is 'occupied' at offset 96 \(8 bytes\) in grid_render.c but 'w1'"),
], ids=["a narrower int", "a shorter array", "a member left out"])
def test_a_drifted_binding_is_refused_naming_the_member_and_the_torch_path_renders(change, named, monkeypatch):
    monkeypatch.setattr(grid_render, "GridFieldArgs", drifted(change))
    field = random_field()
    with torch.no_grad(), pytest.warns(RuntimeWarning, match=f"native kernel grid_render: GridField's {named}.*; "
                                                             "using the torch path"):
        assert grid_render.loaded() is None
        backend.choose_backend.cache_clear()
        assert render_backend(field, "cpu").name == "torch"  # never handed to the kernel
        assert rendered(field, *random_rays(20, 16), True) is None
    backend.choose_backend.cache_clear()


def test_a_binding_with_a_member_added_is_refused_by_size(monkeypatch):
    extra = grid_render.GridFieldArgs._fields_ + [("spare", grid_render._i64)]
    monkeypatch.setattr(grid_render, "GridFieldArgs", type("LongerArgs", (grid_render.ctypes.Structure,),
                                                           {"_fields_": extra}))
    with pytest.warns(RuntimeWarning, match="GridField's member 16 is missing in grid_render.c but 'spare'"):
        assert grid_render.loaded() is None


def test_a_launch_refuses_a_bad_setting_before_any_trial(monkeypatch, tmp_path, capsys):
    from orchestrator import launch

    monkeypatch.setenv(native.NATIVE_ENV, "maybe")
    results = tmp_path / "results"
    assert launch.main(["experiments/quickstart.yaml", "--results", str(results), "--no-mlflow"]) == 2
    assert "$NERFLOC_NATIVE must be on, off or auto" in capsys.readouterr().err
    assert not results.exists()  # nothing planned, started or written
