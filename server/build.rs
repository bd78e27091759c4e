// `sqlx::migrate!` embeds the migration folders; cargo must rebuild when a file is added there.
fn main() {
    println!("cargo:rerun-if-changed=../migrations");
}
