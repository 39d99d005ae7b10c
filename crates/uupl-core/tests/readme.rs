//! The README's Rust example is the quickstart example, verbatim (`tests/test_docs.py`
//! checks the same, and that every Rust block of the docs is an example file).

#[test]
fn readme_shows_the_quickstart_example() {
    let readme = include_str!("../../../README.md");
    let example = include_str!("../examples/quickstart.rs");
    assert!(
        readme.contains(example),
        "README.md must contain examples/quickstart.rs verbatim"
    );
}
