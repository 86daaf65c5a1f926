"""The `certify` command line: the parser, and one module per subcommand that reads its options,
calls the library and prints. Nothing outside this package imports it."""
