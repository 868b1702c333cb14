from bench.bench import command

command()
