from .bench import command

command()
