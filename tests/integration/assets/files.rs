//! Files around an asset: external URIs read only inside the asset's folder, pair outputs (`.gltf` +
//! buffer, RigNet rig + OBJ) whole after a kill at any step, and the CLI's output checks.

use super::*;

/// Writes `json` with its buffer in `strip.bin` beside it as `dir/strip.gltf`, the buffer URI set to `uri`.
fn gltf_with_buffer_uri(dir: &Path, parts: &GlbParts, uri: &str) -> PathBuf {
    let mut json = parts.json.clone();
    json["buffers"] = serde_json::json!([{ "byteLength": parts.bin.len(), "uri": uri }]);
    let path = dir.join("strip.gltf");
    std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
    path
}

#[test]
fn external_buffers_outside_the_asset_folder_are_refused() {
    let parts = GlbParts::of(&strip_rig());
    let outer = tempfile::tempdir().unwrap();
    let dir = outer.path().join("asset");
    std::fs::create_dir(&dir).unwrap();
    // A valid buffer outside the folder: reading it would copy another file's bytes into the output.
    let secret = outer.path().join("secret.bin");
    std::fs::write(&secret, &parts.bin).unwrap();
    std::os::unix::fs::symlink(&secret, dir.join("link.bin")).unwrap();
    std::fs::create_dir(dir.join("folder.bin")).unwrap();
    let absolute = secret.to_str().unwrap().to_string();
    for (uri, reason) in [
        (absolute.as_str(), "absolute path"),
        ("../secret.bin", "leads out"),
        ("%2E%2E/secret.bin", "leads out"),
        ("link.bin", "leads out"),
        ("folder.bin", "not a regular file"),
    ] {
        let err = asset::load(gltf_with_buffer_uri(&dir, &parts, uri)).unwrap_err();
        assert!(matches!(err.cause(), AssetError::MissingBuffer { index: 0, .. }), "{uri}: {err}");
        assert!(err.to_string().contains(reason), "{uri}: {err}");
    }
    std::fs::write(dir.join("inside.bin"), &parts.bin).unwrap();
    let asset = asset::load(gltf_with_buffer_uri(&dir, &parts, "inside.bin")).unwrap();
    assert_same_rig(&strip_rig(), &asset, 1e-6, "buffer inside the folder");
}

#[test]
fn an_external_image_over_the_size_cap_is_left_out_unread() {
    let parts = GlbParts::of(&strip_rig());
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("strip.bin"), &parts.bin).unwrap();
    let mut parts = parts;
    parts.json["images"][0] = serde_json::json!({ "uri": "huge.png" });
    // Sparse: 257 MiB on paper, no blocks on disk.
    std::fs::File::create(dir.path().join("huge.png")).unwrap().set_len(257 << 20).unwrap();
    let path = gltf_with_buffer_uri(dir.path(), &parts, "strip.bin");
    let imported = asset::load_with(&path, &ImportOptions::default()).unwrap();
    assert!(imported.asset.mesh.base_color_texture.is_none());
    let warning = imported.warnings.iter().find(|w| w.contains("base colour texture")).unwrap();
    assert!(warning.contains("huge.png") && warning.contains("more than the 268435456 allowed"), "{warning}");
}

#[test]
fn fuzzed_uris_resolve_only_inside_the_fuzz_base_folder() {
    let corpus = Path::new(ROOT).join("fuzz/corpus/gltf_import");
    let read = |name: &str| asset::fuzzing::gltf(&std::fs::read(corpus.join(name)).unwrap());
    let triangle = read("uri_file.gltf").unwrap();
    assert_eq!(triangle.mesh.positions, [Vec3::ZERO, Vec3::X, Vec3::Y]);
    for seed in [
        "uri_absolute.gltf",
        "uri_dev_zero.gltf",
        "uri_parent.gltf",
        "uri_encoded_parent.gltf",
        "uri_symlink_out.gltf",
    ] {
        match read(seed) {
            Err(AssetError::MissingBuffer { index: 0, reason }) => {
                assert!(reason.contains("absolute") || reason.contains("leads out"), "{seed}: {reason}")
            }
            other => panic!("{seed}: {other:?}"),
        }
    }
}

/// The strip rig moved by `offset` with its root joint renamed: the mesh (in a glTF buffer, an OBJ) and the
/// joint names (in the glTF JSON, the rig text) both tell two versions apart.
fn version(offset: f32, root: &str) -> RiggedAsset {
    let mut rig = strip_rig();
    rig.transform(Mat4::from_translation(Vec3::new(offset, 0.0, 0.0)));
    // Saved as moved, not mapped back to where it came from.
    rig.to_source = Mat4::IDENTITY;
    rig.skeleton.as_mut().unwrap().joints[0].name = root.into();
    rig
}

/// Which of `candidates` the loaded asset is (mesh and joint names from the same one), if any.
fn which(loaded: &RiggedAsset, candidates: &[&RiggedAsset]) -> Option<usize> {
    let root = |a: &RiggedAsset| a.skeleton.as_ref().unwrap().joints[0].name.clone();
    candidates.iter().position(|c| {
        (loaded.mesh.positions[0] - c.mesh.positions[0]).abs().max_element() < 1e-5 && root(loaded) == root(c)
    })
}

#[test]
fn a_kill_at_any_step_of_a_pair_write_leaves_the_old_pair_or_the_new_one() {
    let (old, new) = (version(0.0, "old_root"), version(3.0, "new_root"));
    for name in ["strip.gltf", "strip_rig.txt"] {
        let mut seen_new_at = None;
        let steps = asset::save_commit(Path::new(name), &new, &ExportOptions::default()).unwrap().steps();
        for killed_after in 0..=steps {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join(name);
            asset::save(&path, &old, &ExportOptions::default()).unwrap();
            let commit = asset::save_commit(&path, &new, &ExportOptions::default()).unwrap();
            commit.run_steps(killed_after).unwrap();
            let loaded =
                asset::load(&path).unwrap_or_else(|e| panic!("{name} killed after {killed_after}: {e}"));
            match which(&loaded, &[&old, &new]) {
                Some(0) => assert!(seen_new_at.is_none(), "{name}: old again after the commit point"),
                Some(_) => {
                    seen_new_at.get_or_insert(killed_after);
                }
                None => panic!("{name} killed after step {killed_after}: a mix of the two writes"),
            }
            let companions = std::fs::read_dir(dir.path())
                .unwrap()
                .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with("strip"))
                .count();
            if killed_after == steps {
                assert_eq!(companions, 2, "{name}: the superseded companion is removed");
            }
        }
        assert!(seen_new_at.is_some(), "{name}: the new pair is committed");
    }
}

#[test]
fn pair_outputs_name_content_hashed_companions() {
    let rig = strip_rig();
    let dir = tempfile::tempdir().unwrap();
    let gltf = dir.path().join("strip rig.gltf");
    let commit = asset::save_commit(&gltf, &rig, &ExportOptions::default()).unwrap();
    let plan = commit.describe();
    commit.run().unwrap();
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&gltf).unwrap()).unwrap();
    let uri = json["buffers"][0]["uri"].as_str().unwrap();
    let bin = std::fs::read(dir.path().join(asset::container::percent_decode(uri).unwrap())).unwrap();
    assert_eq!(uri, format!("strip%20rig.{:016x}.bin", rigel::fs::fnv1a(bin.iter().copied())));
    let renames: Vec<&String> = plan.iter().filter(|s| s.starts_with("rename")).collect();
    assert!(
        renames.len() == 2 && renames[1].ends_with("strip rig.gltf"),
        "the .gltf is renamed last: {plan:#?}"
    );
    let txt = dir.path().join("strip_rig.txt");
    asset::save(&txt, &rig, &ExportOptions::default()).unwrap();
    let text = std::fs::read_to_string(&txt).unwrap();
    let mesh = text.lines().next().unwrap().strip_prefix("mesh ").unwrap();
    let obj = std::fs::read(dir.path().join(mesh)).unwrap();
    assert_eq!(mesh, format!("strip_rig.{:016x}.obj", rigel::fs::fnv1a(obj.iter().copied())));
    // A `mesh` record cannot reach outside the rig's folder.
    let outside = text.replacen(&format!("mesh {mesh}"), "mesh %2E%2E/escape.obj", 1);
    std::fs::write(&txt, outside).unwrap();
    let err = asset::load(&txt).unwrap_err();
    assert!(
        matches!(err, AssetError::ExternalFile { .. }) && err.to_string().contains("strip_rig.txt"),
        "{err}"
    );
}

#[test]
fn cli_refuses_outputs_that_cannot_hold_the_result_or_would_overwrite_an_input() {
    let dir = tempfile::tempdir().unwrap();
    let (real, _) = real_assets().into_iter().next().unwrap();
    let input = dir.path().join("in.glb");
    std::fs::copy(&real, &input).unwrap();
    let before = std::fs::read(&input).unwrap();
    let obj = dir.path().join("skinned.obj");
    let txt = dir.path().join("animated_rig.txt");
    let cases: [(Vec<&std::ffi::OsStr>, &str); 4] = [
        (
            vec![
                "skin".as_ref(),
                input.as_ref(),
                "--skeleton".as_ref(),
                input.as_ref(),
                "-o".as_ref(),
                obj.as_ref(),
            ],
            "cannot hold a skeleton and skin weights; write .glb, .gltf, RigNet .txt",
        ),
        (
            vec!["convert".as_ref(), input.as_ref(), "--animate".as_ref(), "-o".as_ref(), txt.as_ref()],
            "cannot hold an animation; write .glb, .gltf",
        ),
        (vec!["convert".as_ref(), input.as_ref(), "-o".as_ref(), input.as_ref()], "pass --force"),
        (vec!["pose".as_ref(), input.as_ref(), "-o".as_ref(), input.as_ref()], "pass --force"),
    ];
    for (args, message) in cases {
        let out = rigel().args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && stderr.contains(message), "{args:?}: {stderr}");
    }
    assert!(!obj.exists() && !txt.exists(), "nothing written");
    assert_eq!(std::fs::read(&input).unwrap(), before, "the input is untouched");
    let out = rigel().arg("convert").arg(&input).arg("-o").arg(&input).arg("--force").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // A mesh-only output of a rigged asset is written, with a warning that the rig is left out.
    let mesh = dir.path().join("mesh.obj");
    let out = rigel().arg("convert").arg(&input).arg("-o").arg(&mesh).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && stderr.contains("holds no skeleton"), "{stderr}");
}
