//! `pliant figures`: regenerates the paper's figures; the README shows the committed PNGs in
//! `docs/figures`, so the command must write exactly those files. The configs are the shipped
//! ones cut to 3 trials per case (the full runs take 45 s of both cores, which would starve the
//! real-time fleet tests running beside this one).

use super::support::{pliant, root, stderr, stdout, write};

const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

#[test]
fn figures_writes_every_png_the_readme_shows() {
    let dir = tempfile::tempdir().unwrap();
    let configs = tempfile::tempdir().unwrap();
    for name in ["exp1.toml", "exp2-1dof.toml", "exp2-2dof.toml", "exp2-3dof.toml", "exp3.toml"] {
        let text = std::fs::read_to_string(root().join("configs").join(name)).unwrap();
        let (head, rest) = text.split_once("max_iterations = ").unwrap();
        let rest = rest.split_once('\n').unwrap().1;
        write(configs.path(), name, &format!("{head}max_iterations = 3\n{rest}"));
    }
    let o = pliant(&["figures", "--configs", configs.path().to_str().unwrap(), "--out", dir.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let mut written: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    written.sort();
    let mut committed: Vec<String> = std::fs::read_dir(root().join("docs/figures"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    committed.sort();
    assert_eq!(written, committed, "docs/figures is out of step with `pliant figures`");
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    for name in &written {
        let png = std::fs::read(dir.path().join(name)).unwrap();
        assert!(png.starts_with(PNG_MAGIC), "{name} is not a PNG");
        assert!(readme.contains(&format!("docs/figures/{name}")), "the README does not show {name}");
    }
    for stem in
        ["fig3_exp1_E", "fig4_exp1_rms_feedback", "fig5_exp1_impact_force", "fig6_exp2_stiffness", "exp2_E", "exp3_E"]
    {
        assert!(written.contains(&format!("{stem}.png")), "missing {stem}.png");
    }
}
