//! `pliant figures`: regenerates the paper's figures; docs/results.md shows the committed PNGs in
//! `docs/figures` (with their SVG and PDF beside them), so the command must write exactly those
//! files. The configs are the shipped
//! ones cut to 3 trials per case (the full runs take 45 s of both cores, which would starve the
//! real-time fleet tests running beside this one).

use super::support::{pliant, root, stderr, stdout, write};

const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

#[test]
fn figures_writes_every_figure_the_results_page_shows() {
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
    let results = std::fs::read_to_string(root().join("docs/results.md")).unwrap();
    for name in &written {
        let bytes = std::fs::read(dir.path().join(name)).unwrap();
        match name.rsplit_once('.').map(|(_, ext)| ext) {
            Some("png") => {
                assert!(bytes.starts_with(PNG_MAGIC), "{name} is not a PNG");
                // One paper column, 3.5 in at 300 dpi.
                assert_eq!(&bytes[16..20], &1050u32.to_be_bytes(), "{name}");
                assert!(results.contains(&format!("figures/{name}")), "docs/results.md does not show {name}");
            }
            Some("svg") => {
                let svg = String::from_utf8(bytes).unwrap();
                assert!(svg.starts_with("<svg width=\"252pt\""), "{name}: {}", &svg[..80]);
                assert!(svg.trim_end().ends_with("</svg>"), "{name} is cut short");
            }
            Some("pdf") => {
                assert!(bytes.starts_with(b"%PDF-") && bytes.len() > 2000, "{name} is not a PDF");
                // Its text is text, in the embedded font (a subset of it).
                let text = String::from_utf8_lossy(&bytes);
                assert!(text.contains("/FontFile2") || text.contains("/FontFile3"), "{name} embeds no font");
            }
            _ => panic!("{name}: not a figure"),
        }
    }
    for stem in
        ["fig3_exp1_E", "fig4_exp1_rms_feedback", "fig5_exp1_impact_force", "fig6_exp2_stiffness", "exp2_E", "exp3_E"]
    {
        for ext in ["png", "svg", "pdf"] {
            assert!(written.contains(&format!("{stem}.{ext}")), "missing {stem}.{ext}");
        }
    }
}
