from diam.cli.app import main

main()
