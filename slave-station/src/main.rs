//! slave-station binary.

fn main() {
    eprintln!("slave-station: not yet implemented (see issue 3)");
    std::process::exit(2);
}
