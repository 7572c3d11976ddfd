fn main() -> anyhow::Result<()> {
    cemd::cli::main()
}
