//! Build metadata for `cell --version` output; the default PUN model is embedded once it exists.
use std::process::Command;

fn main() {
    let rev = Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=CELL_GIT_REV={rev}");
    println!("cargo:rerun-if-changed=.git/HEAD");
    embed_models();
}

/// Writes `OUT_DIR/embedded_models.rs` and `OUT_DIR/embedded_values.rs`: slices of (file stem,
/// bytes) for every `models/*.onnx` (PUN) and `models/*.pval` (learned values), empty when
/// there is none (the binary then asks for `--model`, or plays without a value).
fn embed_models() {
    println!("cargo:rerun-if-changed=models");
    // Checkouts with the same layout sharing one CARGO_TARGET_DIR share this script's output
    // and its freshness: after another checkout (one without models/, say) ran it, our older
    // models/ would look unchanged and its list would be reused. The directory cargo runs in
    // tells the checkouts apart.
    println!("cargo:rerun-if-env-changed=PWD");
    embed("onnx", "embedded_models.rs");
    embed("pval", "embedded_values.rs");
}

fn embed(ext: &str, out_name: &str) {
    // The manifest directory of this run, not the one this script was compiled in: the compiled
    // script is shared too, and a clone it was built in may be gone.
    let manifest = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let dir = std::path::Path::new(&manifest).join("models");
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(&dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == ext))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    let mut code = String::from("&[\n");
    // Paths relative to the crate being compiled, not absolute: two checkouts sharing one
    // CARGO_TARGET_DIR share this script's output, and must each embed their own files.
    for f in &files {
        let stem = f.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        let name = f.file_name().and_then(|s| s.to_str()).unwrap_or_default();
        println!("cargo:rerun-if-changed=models/{name}");
        code.push_str(&format!(
            "    ({stem:?}, include_bytes!(concat!(env!(\"CARGO_MANIFEST_DIR\"), \"/models/{name}\")) as &[u8]),\n"
        ));
    }
    code.push(']');
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").unwrap_or_else(|_| ".".into()));
    if let Err(e) = std::fs::write(out.join(out_name), code) {
        println!("cargo:warning=cannot write {out_name}: {e}");
    }
}
