//! The README's Rust quickstart is the controller example, verbatim.

#[test]
fn readme_shows_the_controller_example() {
    let readme = include_str!("../../../README.md");
    let example = include_str!("../examples/controller.rs");
    assert!(
        readme.contains(example),
        "README.md must contain examples/controller.rs verbatim"
    );
}
