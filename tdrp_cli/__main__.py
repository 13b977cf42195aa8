from tdrp_cli.cli.entry import main

main()
